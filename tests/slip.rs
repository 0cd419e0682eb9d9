//! The slip belt (`belt.model = "slip"`) against independent expectations: with slip disabled
//! it is the two-mass model; a locked crank gives the capstan limit of a fixed-centre belt,
//! `ΔT = 2 T0 tanh(μθ/2)`, at breakaway (μ_max) and while sliding (the traction curve's large-slip
//! μ); a tensioner arm on the slack span holds it near T0 so nothing slips; at rest nothing
//! moves.

use bsg_hil::config::Scenario;
use bsg_hil::plant::slip::Contact;
use bsg_hil::plant::{Plant, PlantInputs, PlantOutputs};

/// The engine start, values passed directly, on RK4 at 20 kHz (the slip belt's integrator; the
/// two-mass comparisons run on it too, so they compare belts, not integrators).
fn scenario(overrides: &[&str]) -> Scenario {
    let mut ov: Vec<String> = vec![
        "bus.link=direct".to_string(),
        "sim.integrator=\"rk4\"".to_string(),
        "sim.substep_hz=20000".to_string(),
    ];
    ov.extend(overrides.iter().map(|s| s.to_string()));
    Scenario::load(std::path::Path::new("config/engine-start.toml"), &ov).expect("config loads")
}

fn drive(p: &mut Plant, torque_nm: f64, fuel: bool, t_s: f64) -> Vec<PlantOutputs> {
    let dt = 1e-4;
    let inp = PlantInputs {
        torque_request_nm: torque_nm,
        inverter_enable: true,
        fuel_enable: fuel,
        engine_torque_request_nm: 0.0,
    };
    (0..(t_s / dt).round() as usize)
        .map(|_| p.step(&inp, dt))
        .collect()
}

/// Slip disabled, no tensioner: the same trajectories as the two-mass model through a whole
/// open-loop start (torque steps, compression, firing), to rounding.
#[test]
fn without_slip_the_belt_is_the_two_mass_model() {
    let mut a = Plant::new(&scenario(&[]).plant_params());
    let mut b =
        Plant::new(&scenario(&["belt.model=\"slip\"", "belt.slip.enabled=false"]).plant_params());
    let mut worst = 0.0f64;
    for (torque, fuel, t) in [(60.0, false, 0.15), (20.0, true, 0.2), (-10.0, true, 0.1)] {
        let (oa, ob) = (
            drive(&mut a, torque, fuel, t),
            drive(&mut b, torque, fuel, t),
        );
        for (x, y) in oa.iter().zip(&ob) {
            worst = worst
                .max((x.omega_bsg_rad_s - y.omega_bsg_rad_s).abs())
                .max((x.omega_ice_rad_s - y.omega_ice_rad_s).abs())
                .max((x.belt_torque_nm - y.belt_torque_nm).abs() / 100.0);
            assert_eq!(y.slip_bsg_pct, 0.0);
            // Span tensions of the linear belt: T0 ± m / (2 r_ICE), as the two-mass reports.
            assert!((x.span_tension_n[0] - y.span_tension_n[0]).abs() < 1e-6);
        }
    }
    let last = a.outputs();
    assert!(last.omega_ice_rad_s > 50.0, "the run must go somewhere");
    assert!(worst < 1e-8, "largest difference {worst}");
}

/// Crank locked (huge inertia, no gas torque), BSG torque 75 N m, fixed centres: the belt
/// transmits at most `r_ICE · 2 T0 tanh(μθ/2)` with θ the smaller wrap (the crank's 170°).
#[test]
fn locked_crank_gives_the_capstan_limit_of_a_fixed_centre_belt() {
    let s = scenario(&[
        "belt.model=\"slip\"",
        "engine.inertia_kg_m2=1e6",
        "engine.gas_torque=false",
    ]);
    let (t0, r_ice) = (s.belt.slip.pretension_n, s.engine.pulley_radius_m);
    let theta = s.belt.slip.wrap_crank_deg.to_radians();
    let limit = |mu: f64| r_ice * 2.0 * t0 * (mu * theta / 2.0).tanh();
    let mu_slide = s.belt.slip.large_slip_ratio * s.belt.slip.mu_max;
    let mut p = Plant::new(&s.plant_params());
    let out = drive(&mut p, 75.0, false, 0.2);
    let peak = out.iter().map(|o| o.belt_torque_nm).fold(0.0, f64::max);
    // Breakaway at μ_max: the peak is the static limit, within one substep's rise.
    assert!(
        (peak - limit(s.belt.slip.mu_max)).abs() < 0.01 * limit(s.belt.slip.mu_max),
        "peak {peak} vs {}",
        limit(s.belt.slip.mu_max)
    );
    // Sliding at large slip: the kinetic limit.
    let end = out.last().unwrap();
    assert!(matches!(p.contact(), Contact::Crank(_)));
    assert!(end.slip_crank_pct.abs() > s.belt.slip.large_slip_pct);
    assert!(
        (end.belt_torque_nm - limit(mu_slide)).abs() < 0.01 * limit(mu_slide),
        "sliding {} vs {}",
        end.belt_torque_nm,
        limit(mu_slide)
    );
    // The spans share 2 T0 (fixed centres) and obey the capstan equation while sliding.
    let [t1, t2] = end.span_tension_n;
    assert!((t1 + t2 - 2.0 * t0).abs() < 1e-6 * t0);
    assert!((t1 / t2 - (mu_slide * theta).exp()).abs() < 1e-6 * t1 / t2);
}

/// The same with a tensioner arm on span 2 (the slack span when the BSG drives): the arm's
/// static balance `k_a (φ_pre − φ) = G T2` holds that span at `T0 − k_a φ / G` instead of letting
/// it go slack, the capacity T2 (e^{μθ} − 1) is then far above the demand, and nothing slips.
#[test]
fn a_tensioner_on_the_slack_span_holds_it_and_nothing_slips() {
    let s = scenario(&[
        "belt.model=\"slip\"",
        "belt.tensioner.arms=1",
        "engine.inertia_kg_m2=1e6",
        "engine.gas_torque=false",
    ]);
    let t0 = s.belt.slip.pretension_n;
    let mut p = Plant::new(&s.plant_params());
    let out = drive(&mut p, 75.0, false, 0.4);
    assert!(out
        .iter()
        .all(|o| o.slip_crank_pct == 0.0 && o.slip_bsg_pct == 0.0));
    assert_eq!(p.contact(), Contact::Stick);
    let end = out.last().unwrap();
    // Static balance at rest: the belt carries the BSG torque less what the stuck bearing holds
    // (at most its breakaway torque).
    let i = s.ratio();
    assert!(
        end.belt_torque_nm >= (75.0 - s.friction.static_nm) * i * 0.99
            && end.belt_torque_nm <= 75.0 * i,
        "belt torque {}",
        end.belt_torque_nm
    );
    let [t1, t2] = end.span_tension_n;
    assert!(t1 > 5.0 * t0, "tight span {t1}");
    let t = &s.belt.tensioner;
    let arm_rad = end.tensioner_deg[1].to_radians();
    assert!(
        arm_rad > 0.1 && arm_rad < t.travel_deg.to_radians(),
        "arm {arm_rad} rad"
    );
    let balance = t0 - t.stiffness_nm_rad * arm_rad / t.path_gain_m_rad;
    assert!(
        (t2 - balance).abs() < 0.02 * t0,
        "slack span {t2} vs arm balance {balance}"
    );
    assert!(t2 > 0.5 * t0, "slack span {t2}");
}

/// At rest with no torque nothing moves, nothing slips, the spans keep T0.
#[test]
fn at_rest_nothing_moves() {
    let s = scenario(&["belt.model=\"slip\"", "belt.tensioner.arms=2"]);
    let mut p = Plant::new(&s.plant_params());
    let out = drive(&mut p, 0.0, false, 0.1);
    for o in &out {
        assert!(o.omega_bsg_rad_s.abs() < 1e-9 && o.slip_bsg_pct == 0.0);
        assert!(o
            .span_tension_n
            .iter()
            .all(|t| (t - 400.0).abs() < 1e-6 && t.is_finite()));
    }
}

#[test]
fn slip_keys_are_validated() {
    let bad = |k: &str| {
        let ov = [
            "belt.model=\"slip\"".to_string(),
            "sim.integrator=\"rk4\"".to_string(),
            "sim.substep_hz=20000".to_string(),
            k.to_string(),
        ];
        Scenario::load(std::path::Path::new("config/engine-start.toml"), &ov)
            .unwrap_err()
            .to_string()
    };
    assert!(bad("belt.slip.large_slip_pct=0.5").contains("belt.slip.large_slip_pct"));
    assert!(bad("belt.tensioner.arms=3").contains("belt.tensioner.arms"));
    assert!(bad("belt.damping_n_s_m=0.0").contains("belt.damping_n_s_m"));
    assert!(bad("belt.slip.wrap_bsg_deg=400").contains("wrap_bsg_deg"));
}

fn start(config: &str, kind: bsg_hil::config::TuningKind) -> bsg_hil::sim::SimRun {
    let s = Scenario::load(std::path::Path::new(config), &[]).expect("config loads");
    bsg_hil::sim::run(&s, kind).expect("runs")
}

/// Engine start with slip. Fixed centres at the paper's 400 N: the belt can carry at most
/// ~25 N m at the BSG (capstan), so the crank contact slides for most of the cranking, far
/// beyond the paper's "over 35 %", and the run-up takes about three times as long. With the
/// two-arm tensioner nothing slides and the start completes as on the two-mass belt. Active
/// damping beats the stiff tuning either way.
#[test]
fn engine_start_slips_without_tensioner_and_not_with_it() {
    use bsg_hil::config::TuningKind::{ActiveDamping, Stiff};
    let loose = start("config/engine-start-slip.toml", ActiveDamping);
    let held = start("config/engine-start-tensioner.toml", ActiveDamping);
    let rigid = start("config/engine-start.toml", ActiveDamping);
    let (bl, bh) = (
        loose.summary.belt.clone().unwrap(),
        held.summary.belt.clone().unwrap(),
    );
    assert!(
        bl.peak_slip_crank_pct > 35.0 && bl.slipping_s > 0.2,
        "{bl:?}"
    );
    assert!(
        bh.peak_slip_crank_pct < 5.0 && bh.min_span_tension_n > 100.0,
        "{bh:?}"
    );
    let t = |r: &bsg_hil::sim::SimRun| r.summary.t_750rpm_s.expect("reaches 750 rpm");
    assert!(
        t(&loose) > 2.0 * t(&rigid),
        "{} vs {}",
        t(&loose),
        t(&rigid)
    );
    assert!(
        (t(&held) / t(&rigid) - 1.0).abs() < 0.1,
        "{} vs {}",
        t(&held),
        t(&rigid)
    );
    assert!(held.summary.idle_held && loose.summary.idle_held);
    for cfg in [
        "config/engine-start-slip.toml",
        "config/engine-start-tensioner.toml",
    ] {
        let (st, ad) = (start(cfg, Stiff), start(cfg, ActiveDamping));
        // On this 1 ms loop the stiff design is unstable: its inverter chatters (torque above
        // the belt band, saturated most of the start), and the belt, whose slip or tensioner
        // limits what it carries, vibrates more than with active damping, not by the paper's
        // margin.
        let (vs, va) = (&st.summary.vibration, &ad.summary.vibration);
        let chatter = vs.bsg_torque_above_band_nm["start"] / va.bsg_torque_above_band_nm["start"];
        assert!(
            chatter > 10.0 && vs.saturated_fraction_start > 0.5,
            "{cfg}: {vs:?}"
        );
        let ratio = st.summary.start_vibration_nm.unwrap() / ad.summary.start_vibration_nm.unwrap();
        assert!(ratio > 1.2, "{cfg}: stiff / AD belt vibration {ratio}");
    }
}
