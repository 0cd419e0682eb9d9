//! Plant and controller against independent expectations: eq. 12 from the linearised model's
//! eigenvalues, the tunings of design notes §2, the damping optimum's step-response promise,
//! energy conservation of the undamped belt, stick/slip at the BSG, and the discrete stability
//! check against a simulation of the same loop.

use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::ecu::tuning;
use bsg_hil::plant::belt::{MechState, TwoMass};
use bsg_hil::plant::{Plant, PlantInputs};
use bsg_hil::sim;
use nalgebra::DMatrix;

/// The engine-start scenario with values passed directly (these tests are about the physics
/// and the controller; the bus has its own tests), on the reference integrator: RK4 at 20 kHz,
/// whose 50 µs grid also carries the fast loops and fine traces some of them set.
fn scenario(overrides: &[&str]) -> Scenario {
    let mut ov: Vec<String> = vec![
        "bus.link=direct".to_string(),
        "sim.integrator=\"rk4\"".to_string(),
        "sim.substep_hz=20000".to_string(),
    ];
    ov.extend(overrides.iter().map(|s| s.to_string()));
    Scenario::load(std::path::Path::new("config/engine-start.toml"), &ov).expect("config loads")
}

/// The drive alone: no gas torque, no friction anywhere, no fuel.
const BARE_DRIVE: &[&str] = &[
    "engine.gas_torque=false",
    "engine.friction_nm=0.0",
    "engine.viscous_friction_nm_s_rad=0.0",
    "friction.coulomb_nm=0.0",
    "friction.static_nm=0.0",
];

/// Numerical Jacobian of the plant's own derivative function over the chosen states
/// (0 twist, 1 ω_BSG, 2 ω_ICE); the others are held at zero (locked).
fn jacobian(m: &TwoMass, states: &[usize]) -> DMatrix<f64> {
    let f = |v: &[f64; 3]| {
        let x = MechState {
            twist_rad: v[0],
            omega_bsg_rad_s: v[1],
            omega_ice_rad_s: v[2],
            theta_crank_rad: 0.0,
        };
        m.derivatives(&x, 0.0, 0.0, 0.0)
    };
    let n = states.len();
    let mut j = DMatrix::zeros(n, n);
    for (c, &sc) in states.iter().enumerate() {
        let h = 1e-6;
        let mut p = [0.0; 3];
        let mut q = [0.0; 3];
        p[sc] = h;
        q[sc] = -h;
        let (fp, fq) = (f(&p), f(&q));
        for (r, &sr) in states.iter().enumerate() {
            j[(r, c)] = (fp[sr] - fq[sr]) / (2.0 * h);
        }
    }
    j
}

fn largest_imag(j: DMatrix<f64>) -> f64 {
    j.complex_eigenvalues()
        .iter()
        .map(|z| z.im.abs())
        .fold(0.0, f64::max)
}

#[test]
fn resonances_from_eigenvalues_match_eq_12() {
    let s = scenario(&["belt.damping_n_s_m=0.0"]);
    let m = TwoMass::new(&s.plant_params());
    // Eq. 12 from Table 1 directly.
    let (jb, ji, i): (f64, f64, f64) = (0.003, 0.12, 0.0753 / 0.0316);
    let kt: f64 = 47_520.0 * 0.0753 * 0.0753;
    let o01 = (kt / (jb * i * i)).sqrt();
    let o02 = (kt / ji).sqrt();
    let o0 = (o01 * o01 + o02 * o02).sqrt();
    let free = largest_imag(jacobian(&m, &[0, 1, 2]));
    let bsg_locked = largest_imag(jacobian(&m, &[0, 2]));
    let ice_locked = largest_imag(jacobian(&m, &[0, 1]));
    for (got, want, name) in [
        (free, o0, "Ω0"),
        (bsg_locked, o02, "Ω02"),
        (ice_locked, o01, "Ω01"),
    ] {
        assert!(
            (got / want - 1.0).abs() < 0.005,
            "{name}: {got} vs eq. 12 {want}"
        );
    }
    // And the design notes' figures (134.38, 47.38, 125.75 rad/s).
    assert!((free / 134.38 - 1.0).abs() < 0.005);
    assert!((bsg_locked / 47.38 - 1.0).abs() < 0.005);
    assert!((ice_locked / 125.75 - 1.0).abs() < 0.005);
}

#[test]
fn tunings_match_design_notes() {
    let s = scenario(&["ecu.t_sigma_override_s=0.0002"]);
    let ad = tuning::compute(&s.ecu_params(), TuningKind::ActiveDamping).unwrap();
    assert!((ad.tc_s / 59.7e-3 - 1.0).abs() < 0.001, "Tc {}", ad.tc_s);
    assert!(
        (ad.kc_nms_rad / 1.078 - 1.0).abs() < 0.001,
        "Kc {}",
        ad.kc_nms_rad
    );
    assert!((ad.d4 / 0.187 - 1.0).abs() < 0.01, "D4 {}", ad.d4);
    let so = tuning::compute(&s.ecu_params(), TuningKind::Stiff).unwrap();
    assert!((so.tc_s / 0.8e-3 - 1.0).abs() < 0.001, "Tc {}", so.tc_s);
    assert!(
        (so.kc_nms_rad / 60.3 - 1.0).abs() < 0.001,
        "Kc {}",
        so.kc_nms_rad
    );
    // Closed-loop poles of the active-damping design: −18.7 ± 30.1j, −38.0, −284 rad/s.
    let m = TwoMass::new(&s.plant_params());
    let a = tuning::closed_loop_coefficients(&m, ad.kc_nms_rad, ad.tc_s);
    let mut poles = tuning::closed_loop_poles(a).expect("converges");
    poles.sort_by(|p, q| q.0.total_cmp(&p.0));
    let want = [(-18.7, 30.1), (-18.7, -30.1), (-38.0, 0.0), (-284.0, 0.0)];
    for w in want {
        let hit = poles.iter().any(|p| {
            (p.0 - w.0).abs() < 0.01 * w.0.abs() && (p.1 - w.1).abs() < 0.3 + 0.01 * w.1.abs()
        });
        assert!(hit, "pole {w:?} not in {poles:?}");
    }
    // T_Σ computed from the loop when not overridden: T_m + T_s/2 + delay.
    let can = scenario(&[]);
    let t = tuning::compute(&can.ecu_params(), TuningKind::Stiff).unwrap();
    assert!((t.t_sigma_s - (0.16e-3 + 0.5e-3 + 1e-3)).abs() < 1e-12);
    assert_eq!(
        t.t_sigma_source,
        bsg_hil::ecu::tuning::TSigmaSource::Computed
    );
}

/// Overshoot and 0→100 % rise time (in T_e) of i·ω_ICE after a small speed step.
fn step_figures(extra: &[&str]) -> (f64, f64) {
    let mut ov: Vec<&str> = BARE_DRIVE.to_vec();
    ov.extend_from_slice(&[
        "ecu.tuning=active-damping",
        "ecu.start.crank_speed_rpm=100.0",
        "ecu.start.timeout_s=10.0",
        "scenario.duration_s=1.0",
        "sim.trace_period_s=0.0001",
    ]);
    ov.extend_from_slice(extra);
    let s = scenario(&ov);
    let run = sim::run(&s, TuningKind::ActiveDamping).unwrap();
    let target = bsg_hil::rpm_to_rad_s(100.0);
    let crank: Vec<f64> = run.trace.iter().map(|r| r.omega_ice_rad_s).collect();
    let t: Vec<f64> = run.trace.iter().map(|r| r.t_s).collect();
    // Stays linear: far from the torque limit.
    assert!(run.trace.iter().all(|r| !r.saturated));
    let peak = crank.iter().cloned().fold(0.0, f64::max);
    let rise = sim::metrics::first_crossing(&t, &crank, target).expect("reaches the reference");
    (
        (peak / target - 1.0) * 100.0,
        rise / run.summary.tuning.te_s,
    )
}

/// Overshoot (%) and 0→100 % rise (in T_e) of `1 / (a4 s⁴ + a3 s³ + a2 s² + a1 s + 1)` with the
/// active-damping gains (eqs. 15-19), by RK4 on the ODE itself: independent of the plant code.
fn eq15_step_figures(s: &Scenario) -> (f64, f64) {
    let ad = tuning::compute(&s.ecu_params(), TuningKind::ActiveDamping).unwrap();
    let a =
        tuning::closed_loop_coefficients(&TwoMass::new(&s.plant_params()), ad.kc_nms_rad, ad.tc_s);
    // y⁗ = (1 − y − a1 y′ − a2 y″ − a3 y‴) / a4
    let f = |x: [f64; 4]| {
        [
            x[1],
            x[2],
            x[3],
            (1.0 - x[0] - a[0] * x[1] - a[1] * x[2] - a[2] * x[3]) / a[3],
        ]
    };
    let h = 1e-6;
    let (mut x, mut peak, mut rise) = ([0.0; 4], 0.0_f64, None);
    for k in 0..1_000_000 {
        let k1 = f(x);
        let k2 = f(std::array::from_fn(|i| x[i] + 0.5 * h * k1[i]));
        let k3 = f(std::array::from_fn(|i| x[i] + 0.5 * h * k2[i]));
        let k4 = f(std::array::from_fn(|i| x[i] + h * k3[i]));
        x = std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        peak = peak.max(x[0]);
        if rise.is_none() && x[0] >= 1.0 {
            rise = Some((k + 1) as f64 * h);
        }
    }
    ((peak - 1.0) * 100.0, rise.unwrap() / a[0])
}

#[test]
fn active_damping_step_keeps_the_damping_optimum_promise() {
    // Paper: ~6 % overshoot, rise 1.8-2.1 T_e; acceptance 3-8 %, 1.6-2.3 T_e. The design is
    // continuous, so it is held to that at the fast loop (20 kHz, no bus), and to the step
    // response of eq. 15's denominator itself (T_m and sampling neglected there).
    let fast = [
        "ecu.cycle_s=0.00005",
        "ecu.loop_delay_s=0.0",
        "inverter.speed_report_period_s=0.00005",
    ];
    let (os, rise) = step_figures(&fast);
    let (os15, rise15) = eq15_step_figures(&scenario(&[]));
    eprintln!(
        "fast loop: overshoot {os:.2} %, rise {rise:.3} T_e; eq. 15: {os15:.2} %, {rise15:.3} T_e"
    );
    assert!((3.0..=8.0).contains(&os), "fast loop: overshoot {os:.2} %");
    assert!((1.6..=2.3).contains(&rise), "fast loop: rise {rise:.2} T_e");
    assert!(
        (os - os15).abs() < 0.5,
        "plant {os:.2} % vs eq. 15 {os15:.2} %"
    );
    assert!(
        (rise - rise15).abs() < 0.05,
        "plant {rise:.3} vs eq. 15 {rise15:.3} T_e"
    );
    // On the 1 ms CAN loop (T_Σ = 1.66 ms, which the design ignores) it degrades gracefully,
    // since the damping-optimum design depends on Ω02 only: measured 9.1 %. Past 12 % would be a
    // regression.
    let (os, rise) = step_figures(&[]);
    eprintln!("1 ms CAN loop: overshoot {os:.2} %, rise {rise:.3} T_e");
    assert!(os < 12.0, "CAN loop: overshoot {os:.2} %");
    assert!((1.4..=2.3).contains(&rise), "CAN loop: rise {rise:.2} T_e");
    // With the PI zero on the reference (b = 1) the same design overshoots far more (~29 %).
    let (os, _) = step_figures(&[
        "ecu.setpoint_weight=1.0",
        "ecu.cycle_s=0.00005",
        "ecu.loop_delay_s=0.0",
        "inverter.speed_report_period_s=0.00005",
    ]);
    assert!(os > 20.0, "b=1 overshoot {os:.1} %");
}

#[test]
fn undamped_belt_conserves_energy() {
    let mut ov = BARE_DRIVE.to_vec();
    ov.push("belt.damping_n_s_m=0.0");
    let s = scenario(&ov);
    let mut p = Plant::new(&s.plant_params());
    p.set_state(MechState {
        twist_rad: 0.05,
        omega_bsg_rad_s: 100.0,
        omega_ice_rad_s: 30.0,
        theta_crank_rad: 1.0,
    });
    let m = *p.mechanics();
    let e0 = m.energy_j(p.state());
    let off = PlantInputs::default();
    let (mut lo, mut hi, mut reversals) = (e0, e0, 0);
    let mut last_twist = p.state().twist_rad;
    for _ in 0..1000 {
        p.step(&off, 1e-3);
        let e = m.energy_j(p.state());
        lo = lo.min(e);
        hi = hi.max(e);
        if p.state().twist_rad * last_twist < 0.0 {
            reversals += 1;
        }
        last_twist = p.state().twist_rad;
    }
    assert!(
        (hi - lo) / e0 < 1e-3,
        "energy drifted by {:.2e}",
        (hi - lo) / e0
    );
    // The belt did oscillate (the test is not vacuous): ~2 Ω0/2π ≈ 43 twist reversals in 1 s.
    assert!((38..=48).contains(&reversals), "{reversals} reversals");
    // With damping on, the same start loses energy.
    let s = scenario(BARE_DRIVE);
    let mut p = Plant::new(&s.plant_params());
    p.set_state(MechState {
        twist_rad: 0.05,
        omega_bsg_rad_s: 100.0,
        omega_ice_rad_s: 30.0,
        theta_crank_rad: 1.0,
    });
    for _ in 0..1000 {
        p.step(&off, 1e-3);
    }
    assert!(m.energy_j(p.state()) < 0.99 * e0);
}

#[test]
fn bsg_sticks_below_breakaway_and_stops_without_chatter() {
    let s = scenario(&["engine.gas_torque=false"]);
    let mut p = Plant::new(&s.plant_params());
    let req = |t| PlantInputs {
        torque_request_nm: t,
        inverter_enable: true,
        fuel_enable: false,
        engine_torque_request_nm: 0.0,
    };
    // 11 N m < M_S = 12 N m (the belt is slack at rest): no motion at all.
    for _ in 0..200 {
        let o = p.step(&req(11.0), 1e-3);
        assert_eq!(o.omega_bsg_rad_s, 0.0);
    }
    // 30 N m breaks away.
    let mut o = p.outputs();
    for _ in 0..100 {
        o = p.step(&req(30.0), 1e-3);
    }
    assert!(o.omega_bsg_rad_s > 10.0);
    // Torque off: friction brings the drive to rest, and it stays at exactly zero.
    let mut sign_changes = 0;
    let mut last = o.omega_bsg_rad_s;
    for _ in 0..3000 {
        o = p.step(&req(0.0), 1e-3);
        if o.omega_bsg_rad_s * last < 0.0 {
            sign_changes += 1;
        }
        if o.omega_bsg_rad_s != 0.0 {
            last = o.omega_bsg_rad_s;
        }
        assert!(o.omega_bsg_rad_s.is_finite());
    }
    assert_eq!(o.omega_bsg_rad_s, 0.0, "at rest at the end");
    assert!(sign_changes <= 2, "{sign_changes} reversals: chatter");
}

#[test]
fn discrete_check_predicts_the_simulated_growth() {
    // Stiff design on the 1 ms CAN loop, no friction, a reference so small that the torque
    // stays far inside the (highest allowed) limits: the analysis says |z| = r.
    let mut ov = BARE_DRIVE.to_vec();
    ov.extend_from_slice(&[
        "inverter.max_torque_nm=1000",
        "inverter.max_power_w=1e6",
        "inverter.speed_resolution_rpm=1e-11",
        "ecu.start.crank_speed_rpm=0.000001",
        "ecu.start.timeout_s=10.0",
        "scenario.duration_s=0.04",
        "sim.trace_period_s=0.00005",
    ]);
    let s = scenario(&ov);
    let run = sim::run(&s, TuningKind::Stiff).unwrap();
    let r = run.summary.tuning.discrete_max_root;
    assert!(r > 1.2, "unstable by the analysis: {r}");
    assert!(!run.summary.diverged);
    // Envelope of the BSG speed error over two windows 20 ms (20 samples) apart.
    let target = bsg_hil::rpm_to_rad_s(0.000001) * s.ratio();
    let peak = |a: f64, b: f64| {
        run.trace
            .iter()
            .filter(|x| x.t_s >= a && x.t_s < b)
            .map(|x| (x.omega_bsg_rad_s - target).abs())
            .fold(0.0, f64::max)
    };
    let (early, late) = (peak(0.010, 0.020), peak(0.030, 0.040));
    let per_sample = (late / early).powf(1.0 / 20.0);
    assert!(
        (per_sample / r - 1.0).abs() < 0.03,
        "simulated {per_sample:.4} vs analysis {r:.4}"
    );
}
