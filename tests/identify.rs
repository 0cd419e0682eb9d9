//! Identifying the belt through the inverter (`bsg-hil identify`), offline: the ECU excites at
//! idle, the analysis sees only its own record (excitation, request, the BSG speed the
//! inverter reported, quantised to 0.25 rpm), and the expectations are the plant's true values
//! (eq. 12), independent of the fit: Ω0 = √(k_T (J_BSG i² + J_ICE) / (J_BSG i² J_ICE)),
//! Ω02 = √(k_T / J_ICE), d_L, and the tunings computed from the true plant.

use std::path::Path;

use bsg_hil::config::Scenario;
use bsg_hil::ident;

const K_L: f64 = 47520.0;
const D_L: f64 = 10.0;

fn scenario(set: &[String]) -> Scenario {
    Scenario::load(Path::new("config/identify.toml"), set).unwrap()
}

/// A run of `s` offline and the identification from the ECU's record of it.
fn identify_run(s: Scenario) -> (Scenario, ident::Identification) {
    let r = bsg_hil::sim::run(&s, s.ecu.tuning).unwrap();
    let id = ident::identify(&s, &r.ecu_trace).unwrap();
    (s, id)
}

/// The active-damping tuning from the identified plant within 5 % of the true plant's, and as
/// stable at the loop.
fn assert_active_damping_tuning_close(s: &Scenario, id: &ident::Identification) {
    let t = ident::tunings(s).unwrap();
    let a = &id.tunings.active_damping;
    let truth = &t.active_damping;
    assert!(
        rel(a.kc_nms_rad, truth.kc_nms_rad) < 0.05,
        "{a:?} vs {truth:?}"
    );
    assert!(rel(a.tc_s, truth.tc_s) < 0.05, "{a:?} vs {truth:?}");
    assert_eq!(a.discrete_stable, truth.discrete_stable);
}

/// True Ω0, Ω02 of a scenario's plant.
fn truth(s: &Scenario) -> (f64, f64) {
    let (_, o02, o0) = bsg_hil::plant::belt::TwoMass::new(&s.plant_params()).resonances_rad_s();
    (o0, o02)
}

fn identify(set: &[String]) -> (Scenario, ident::Identification) {
    identify_run(scenario(set))
}

fn rel(a: f64, b: f64) -> f64 {
    (a / b - 1.0).abs()
}

#[test]
fn the_nominal_belt_and_the_tunings_from_it() {
    let (s, id) = identify(&[]);
    let (o0, o02) = truth(&s);
    assert!(
        rel(id.omega0_rad_s, o0) < 0.03,
        "Ω0 {} vs {o0}",
        id.omega0_rad_s
    );
    assert!(
        rel(id.omega02_rad_s, o02) < 0.03,
        "Ω02 {} vs {o02}",
        id.omega02_rad_s
    );
    assert!(rel(id.belt_stiffness_n_m, K_L) < 0.03);
    assert!(
        rel(id.belt_damping_n_s_m, D_L) < 0.2,
        "d_L {}",
        id.belt_damping_n_s_m
    );
    // Ω0 and Ω02 within three of their stated 95 % bounds plus 0.5 % (a bound from coherence
    // alone does not know the fit's model error).
    assert!((id.omega0_rad_s - o0).abs() < 3.0 * id.omega0_rad_s_ci95 + 0.005 * o0);
    assert!((id.omega02_rad_s - o02).abs() < 3.0 * id.omega02_rad_s_ci95 + 0.005 * o02);
    // The tunings from the identified plant against those from the true plant.
    assert_active_damping_tuning_close(&s, &id);
    let t = ident::tunings(&s).unwrap();
    assert!(rel(id.tunings.stiff.kc_nms_rad, t.stiff.kc_nms_rad) < 0.05);
    // The fit explains the data as well as the coherence expects.
    assert!(id.fit.rms_residual < 1.0, "{}", id.fit.rms_residual);
}

/// `--set` keys for a plant whose belt stiffness is `f` × nominal (damping (2 − f) ×) while the
/// ECU assumes the nominal belt, identified with `signal` as offered (README "Identifying the
/// belt"): a sweep visits each frequency once, a fifth of the multisine's energy per bin, so it
/// runs 20 s; it puts its whole amplitude on the belt mode as it passes it, so at 2 N m (5 N m
/// swings the stiffer belt to ±300 N m and the BSG's speed through zero); the PRBS, whose power
/// is the multisine's twice over at the same peak, at 4 N m.
fn belt_off(signal: &str, f: f64) -> Vec<String> {
    let mut set = vec![
        format!("ecu.identify.signal={signal}"),
        format!("belt.stiffness_n_m={}", K_L * f),
        format!("belt.damping_n_s_m={}", D_L * (2.0 - f)),
        format!("ecu.assumed.belt_stiffness_n_m={K_L}"),
        format!("ecu.assumed.belt_damping_n_s_m={D_L}"),
    ];
    if signal == "chirp" {
        set.push("ecu.identify.duration_s=20".into());
        set.push("scenario.duration_s=22".into());
        set.push("ecu.identify.amplitude_nm=2".into());
    }
    if signal == "prbs" {
        set.push("ecu.identify.amplitude_nm=4".into());
    }
    set
}

/// The active-damping tuning of the plant as it truly is (the ECU assuming the true belt).
fn true_tuning(set: &[String], f: f64) -> bsg_hil::ecu::tuning::Tuning {
    let mut set = set.to_vec();
    set.push(format!("ecu.assumed.belt_stiffness_n_m={}", K_L * f));
    set.push(format!(
        "ecu.assumed.belt_damping_n_s_m={}",
        D_L * (2.0 - f)
    ));
    ident::tunings(&scenario(&set)).unwrap().active_damping
}

#[test]
fn a_belt_30_percent_off_what_the_ecu_assumes_with_each_excitation() {
    // The plant's belt stiffness ×0.7 or ×1.3 (damping the other way), the ECU still assuming
    // the nominal belt, at identify.toml's 1000 rpm idle (the second order clear of the mode).
    // Tolerances (the measured figures: README "Identifying the belt"): Ω0 within 1 %, Ω02 within 2 % for the
    // multisine and the PRBS and 3 % for the chirp, the damping within 20 %, the active-damping
    // tuning from the identified plant within 5 % of the true plant's; nothing warned.
    for signal in ["multisine", "chirp", "prbs"] {
        for f in [0.7, 1.3] {
            let set = belt_off(signal, f);
            let (s, id) = identify(&set);
            let (o0, o02) = truth(&s);
            let what = format!(
                "{signal} k×{f}: Ω0 {} vs {o0}, Ω02 {} vs {o02}, d_L {}",
                id.omega0_rad_s, id.omega02_rad_s, id.belt_damping_n_s_m
            );
            assert!(rel(id.omega0_rad_s, o0) < 0.01, "{what}");
            let tol = if signal == "chirp" { 0.03 } else { 0.02 };
            assert!(rel(id.omega02_rad_s, o02) < tol, "{what}");
            assert!(rel(id.belt_damping_n_s_m, D_L * (2.0 - f)) < 0.2, "{what}");
            // The design it proposes moves with the truth, away from the assumption.
            let (a0, a02) = (id.assumed_omega0_rad_s, id.assumed_omega02_rad_s);
            assert!(
                (id.omega02_rad_s - o02).abs() < 0.3 * (a02 - o02).abs(),
                "{what}"
            );
            assert!(
                (id.omega0_rad_s - o0).abs() < 0.1 * (a0 - o0).abs(),
                "{what}"
            );
            let (a, t) = (&id.tunings.active_damping, true_tuning(&set, f));
            assert!(
                rel(a.kc_nms_rad, t.kc_nms_rad) < 0.05,
                "{what}: {a:?} vs {t:?}"
            );
            assert!(rel(a.tc_s, t.tc_s) < 0.05, "{what}: {a:?} vs {t:?}");
            assert!(id.warnings.is_empty(), "{what}: {:?}", id.warnings);
            assert!(
                (id.crank_speed_rpm - 1000.0).abs() < 30.0,
                "{}",
                id.crank_speed_rpm
            );
        }
    }
}

#[test]
fn an_engine_order_on_the_belt_mode_is_told_with_the_idle_to_use() {
    // The stiffer belt (Ω0 24.4 Hz) at the start's 800 rpm idle: the second order (26.7 Hz)
    // sits 9 % above the mode, where the firing alone swings the BSG between 500 and 3250 rpm
    // and an excitation tips it through zero: no small-signal damping to read (measured −33 /
    // −45 / +28 %). Ω0 and Ω02 hold; the warning says so and proposes an idle that moves the
    // order 25 % above Ω0.
    for signal in ["multisine", "chirp", "prbs"] {
        let mut set = belt_off(signal, 1.3);
        set.push("engine.idle_speed_rpm=800".into());
        let (s, id) = identify(&set);
        let (o0, o02) = truth(&s);
        let what = format!(
            "{signal}: Ω0 {} vs {o0}, Ω02 {} vs {o02}",
            id.omega0_rad_s, id.omega02_rad_s
        );
        assert!(rel(id.omega0_rad_s, o0) < 0.01, "{what}");
        assert!(rel(id.omega02_rad_s, o02) < 0.03, "{what}");
        // The order, and (where the excitation tips the nearly stalled BSG through zero) the
        // stall: both said.
        let orders: Vec<&String> = id
            .warnings
            .iter()
            .filter(|w| w.contains("order ("))
            .collect();
        assert_eq!(orders.len(), 1, "{what}: {:?}", id.warnings);
        let stalled = id.bsg_speed_min_rpm < 0.25 * id.bsg_speed_mean_rpm;
        assert_eq!(
            id.warnings.len(),
            1 + usize::from(stalled),
            "{what}: {:?}",
            id.warnings
        );
        let w = orders[0];
        assert!(
            w.contains("second order") && w.contains("damping does not"),
            "{w}"
        );
        // 1.25 Ω0 / (2 × 2π) × 60: the idle it proposes, from the identified Ω0.
        let proposed = 1.25 * id.omega0_rad_s / (2.0 * std::f64::consts::PI) * 60.0 / 2.0;
        assert!(w.contains(&format!("{proposed:.0} rpm")), "{w}");
    }
}

#[test]
fn the_override_it_writes_loads_and_designs_from_the_identified_plant() {
    let (s, id) = identify(&[]);
    let dir = std::env::temp_dir().join(format!("bsg-hil-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let over = dir.join("identified.toml");
    std::fs::write(&over, ident::assumed_toml(&id, "a test")).unwrap();
    let main = dir.join("with-identified.toml");
    let base = std::fs::canonicalize("config/engine-start.toml").unwrap();
    std::fs::write(
        &main,
        format!(
            "include = [{:?}, \"identified.toml\"]\n",
            base.display().to_string()
        ),
    )
    .unwrap();
    let t = Scenario::load(&main, &[]).unwrap();
    let a = &t.ecu.assumed;
    assert!(rel(a.belt_stiffness_n_m.unwrap(), id.belt_stiffness_n_m) < 1e-3);
    assert!(rel(a.engine_inertia_kg_m2.unwrap(), id.engine_inertia_kg_m2) < 1e-3);
    let _ = s;
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_record_without_its_excitation_is_refused() {
    let s = scenario(&["scenario.duration_s=1.0".into()]);
    let r = bsg_hil::sim::run(&s, s.ecu.tuning).unwrap();
    // The run ends before the excitation's 10 s: refused, saying where it ends.
    assert!(matches!(
        ident::identify(&s, &r.ecu_trace),
        Err(ident::IdentError::NoWindow(m)) if m.contains("before the excitation's end")
    ));
    let plain = Scenario::load(Path::new("config/engine-start.toml"), &[]).unwrap();
    assert!(matches!(
        ident::identify(&plain, &r.ecu_trace),
        Err(ident::IdentError::NoExcitation)
    ));
}

#[test]
fn with_measurement_noise_and_a_coarser_speed_report() {
    // 3 rpm of white noise on each 1 ms speed report, quantised to 1 rpm (the bench's default is
    // 0.25 rpm without noise). The engine's firing is the larger disturbance at idle: the
    // bounds stay those of the noiseless plant, and the coherence is reported.
    for signal in ["multisine", "chirp", "prbs"] {
        // Each as offered, on the nominal belt.
        let mut set = belt_off(signal, 1.0);
        set.push("inverter.speed_noise_rpm=3".into());
        set.push("inverter.speed_resolution_rpm=1".into());
        let (s, id) = identify(&set);
        let (o0, o02) = truth(&s);
        let what = format!(
            "{signal}: Ω0 {} vs {o0}, Ω02 {} vs {o02}, d_L {}",
            id.omega0_rad_s, id.omega02_rad_s, id.belt_damping_n_s_m
        );
        assert!(rel(id.omega0_rad_s, o0) < 0.01, "{what}");
        assert!(rel(id.omega02_rad_s, o02) < 0.03, "{what}");
        assert!(rel(id.belt_damping_n_s_m, D_L) < 0.2, "{what}");
        assert!(
            id.coherence_mean > 0.7 && id.coherence_min < id.coherence_mean,
            "{what}"
        );
    }
}

#[test]
fn a_vendor_inverter_on_its_10_ms_loop() {
    // config/identify-vendor.toml: the vendor inverter's DBC, checksum and 10 ms loop, a
    // multisine to 25 Hz for 20 s. What the ECU measures there is the sampled response of a
    // held request (src/ident/sampled.rs), and it is fitted as such: measured Ω0 +0.3 %, Ω02
    // +0.3 %, d_L −3 %. (The continuous fit read Ω02 6.6 % high on this record: the hold's
    // aliases fill the anti-resonance.)
    let s = Scenario::load(Path::new("config/identify-vendor.toml"), &[]).unwrap();
    assert_eq!(s.ecu.cycle_s, 0.010);
    let (s, id) = identify_run(s);
    let (o0, o02) = truth(&s);
    let what = format!(
        "Ω0 {} vs {o0}, Ω02 {} vs {o02}, d_L {}",
        id.omega0_rad_s, id.omega02_rad_s, id.belt_damping_n_s_m
    );
    assert!(rel(id.omega0_rad_s, o0) < 0.03, "{what}");
    assert!(rel(id.omega02_rad_s, o02) < 0.03, "{what}");
    assert!(rel(id.belt_damping_n_s_m, D_L) < 0.2, "{what}");
    // The loop's delay as configured: the ECU's hold of one cycle (ecu.loop_delay_s), the
    // inverter's dead time and the report's age, within a cycle.
    assert!(
        (id.loop_delay_s - s.ecu.loop_delay_s).abs() < s.ecu.cycle_s,
        "{}",
        id.loop_delay_s
    );
    assert_active_damping_tuning_close(&s, &id);
}

#[test]
fn a_sweeps_belt_swing_is_the_plants_and_a_sweep_that_stalls_the_bsg_is_told() {
    // The stiffer belt at identify.toml's 1000 rpm idle, chirp of 20 s. The expectation is the
    // plant's own belt torque: the excitation's share of it is the run with the chirp less the
    // same run with a chirp too small to matter (the runs are deterministic), over the
    // excitation's window.
    let base = belt_off("chirp", 1.3);
    let with_amplitude = |a: f64| {
        let mut set = base.clone();
        set.push(format!("ecu.identify.amplitude_nm={a}"));
        let s = scenario(&set);
        let run = bsg_hil::sim::run(&s, s.ecu.tuning).unwrap();
        let id = ident::identify(&s, &run.ecu_trace).unwrap();
        (run.trace, id)
    };
    let (quiet, _) = with_amplitude(0.01);
    let share = |trace: &[bsg_hil::sim::TraceRow], [from, to]: [f64; 2]| {
        trace
            .iter()
            .zip(&quiet)
            .filter(|(r, _)| r.t_s >= from && r.t_s < to)
            .map(|(r, q)| (r.belt_torque_nm - q.belt_torque_nm).abs())
            .fold(0.0, f64::max)
    };
    let (trace1, id1) = with_amplitude(1.0);
    let (trace2, id) = with_amplitude(2.0);
    let truth = share(&trace2, id.window_s);
    // Linear at 2 N m: twice the 1 N m share, within 3 %.
    let truth1 = share(&trace1, id1.window_s);
    assert!(rel(truth, 2.0 * truth1) < 0.03, "{truth} vs 2 x {truth1}");
    // Within 15 %: the model's peak goes with the inverse of its fitted damping (+11 % here),
    // and it leaves out the ECU's feedback on the response.
    assert!(
        rel(id.belt_torque_swing_nm, truth) < 0.15,
        "predicted ±{} N m, the plant's ±{truth}",
        id.belt_torque_swing_nm
    );
    assert!(id.warnings.is_empty(), "{:?}", id.warnings);
    assert!(id.bsg_speed_min_rpm > 0.25 * id.bsg_speed_mean_rpm);
    // At 5 N m the sweep swings the belt to ±300 N m at its mode and the BSG's speed through
    // zero, where its dry friction flips: said, with the amplitudes offered.
    let (_, id5) = with_amplitude(5.0);
    assert!(id5.bsg_speed_min_rpm < 0.25 * id5.bsg_speed_mean_rpm);
    assert!(
        id5.warnings
            .iter()
            .any(|w| w.contains("near a stop") && w.contains("offered: multisine 5, chirp 2")),
        "{:?}",
        id5.warnings
    );
}

#[test]
fn a_fast_narrow_chirp_is_fitted_from_the_design_when_its_band_edge_misleads_the_first_start() {
    // A user's scenario that once stopped with "the loop's matrix is not finite": a belt of
    // 52 000 N/m, a chirp of 2 N m over 5-35 Hz in 12 s. Its response's highest peak above the
    // notch is the chirp's leakage at 35 Hz, not the belt mode (22.4 Hz), so the start read
    // from it was far off and every fit from it ran the crank's inertia to infinity. The fit
    // also starts from the plant the ECU assumes. With the assumed belt stiffness 24 % under or
    // 19 % over the truth it lands near the truth: Ω0 within 1 %, Ω02 within 10 % (a chirp of
    // 14 oct/min; measured +1.8 % with 24 % under, until the start's first torque waited a
    // cycle for the inverter's torque control: then +8.1 %, ± 0.3 %, on a run 1 ms later. So
    // fast a sweep leaves Ω02 to the fit's local optimum; the warning below says so). With the
    // assumption off everywhere (belt, damping, both inertias 20 %) the fit of so fast a sweep
    // depends on its start (measured: Ω02 +8 %, or Ω0 +6 %, bounds far tighter than that): it
    // ends with an answer, finite and within 10 %, and the fast sweep is warned of either way.
    let truth_plant = scenario(&["belt.stiffness_n_m=52000".to_string()]);
    let (j_ice, j_bsg) = (
        truth_plant.engine.inertia_kg_m2,
        truth_plant.bsg.inertia_kg_m2,
    );
    // (assumed stiffness, the other assumptions' factor, tolerance on Ω0, on Ω02)
    let cases = [
        (36000.0, None, 0.01, 0.10),
        (61776.0, None, 0.01, 0.10),
        (36000.0, Some(1.2), 0.10, 0.10),
        (61776.0, Some(0.8), 0.10, 0.10),
    ];
    for (assumed, off, tol0, tol02) in cases {
        let set: Vec<String> = [
            "ecu.identify.signal=chirp",
            "belt.stiffness_n_m=52000",
            "ecu.identify.amplitude_nm=2",
            "ecu.identify.f_min_hz=5",
            "ecu.identify.f_max_hz=35",
            "ecu.identify.duration_s=12",
            "scenario.duration_s=14",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("ecu.assumed.belt_stiffness_n_m={assumed}")])
        .chain(off.into_iter().flat_map(|f| {
            [
                format!("ecu.assumed.belt_damping_n_s_m={}", D_L * f),
                format!("ecu.assumed.engine_inertia_kg_m2={}", j_ice * f),
                format!("ecu.assumed.bsg_inertia_kg_m2={}", j_bsg / f),
            ]
        }))
        .collect();
        let (s, id) = identify(&set);
        let (o0, o02) = truth(&s);
        let what = format!(
            "assumed {assumed}, off {off:?}: Ω0 {} vs {o0}, Ω02 {} vs {o02}",
            id.omega0_rad_s, id.omega02_rad_s
        );
        assert!(
            id.omega0_rad_s.is_finite() && id.omega02_rad_s.is_finite(),
            "{what}"
        );
        assert!(rel(id.omega0_rad_s, o0) < tol0, "{what}");
        assert!(rel(id.omega02_rad_s, o02) < tol02, "{what}");
        assert!(
            id.warnings.iter().any(|w| w.contains("oct/min")),
            "{what}: {:?}",
            id.warnings
        );
    }
}
