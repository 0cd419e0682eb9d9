//! The exact two-mass integrator (`sim.integrator = "exact"`) against the reference, the
//! 20 kHz RK4: every shipped scenario that uses it, run both ways, every summary figure.
//!
//! Tolerance: 1 % of the reference figure (the bar). Two kinds of figure are quantised
//! and get their quantum instead when it is larger: fractions of trace rows
//! (`*_fraction_*`: one row of the window, at most 1/500 here) and times of events found on
//! the trace grid (`t_*`: one substep of the faster run, 250 µs at most). Figures that describe the run rather
//! than its physics (wall time, real-time factor, the substep itself) are not compared. The
//! reference's own uncertainty is below this: RK4 at 40 kHz moves no figure of these scenarios
//! by more than 0.9 % against 20 kHz (measured on the vendor loop, the most sensitive one).

mod common;

use std::path::{Path, PathBuf};

use bsg_hil::config::Scenario;
use bsg_hil::plant::params::Integrator;

/// A summary's figures, flattened as the sweep flattens them (`vibration.belt_nm.start`): its
/// numbers, and everything else (flags, names, warnings) but the integrator's name.
type Figures = (Vec<(String, f64)>, Vec<(String, String)>);

fn summary(s: &Scenario) -> Figures {
    let run = bsg_hil::sim::run(s, s.ecu.tuning).expect("runs");
    let (mut numbers, mut flags) = (Vec::new(), Vec::new());
    for (k, v) in bsg_hil::sweep::results::flatten(&run.summary) {
        match v.as_f64() {
            Some(x) => numbers.push((k, x)),
            None if k != "integrator" => flags.push((k, v.to_string())),
            None => {}
        }
    }
    (numbers, flags)
}

/// A key file for authenticated messages (owner-only, as the loader demands).
fn test_key() -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-keys");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("integrator.key");
    if !f.exists() {
        std::fs::write(&f, "000102030405060708090a0b0c0d0e0f").unwrap();
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    f
}

/// Not physics: how the run went on this machine, or the setting that differs.
fn about_the_run(key: &str) -> bool {
    ["realtime_factor", "wall", "substep_hz", "latency", "timing"]
        .iter()
        .any(|k| key.contains(k))
}

#[test]
fn every_shipped_scenario_on_the_exact_integrator_is_within_1_percent_of_20_khz_rk4() {
    let mut checked = Vec::new();
    for path in common::shipped_scenarios() {
        let s = Scenario::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        if s.sim.integrator != Integrator::Exact {
            continue;
        }
        // Authenticated messages read their key when the DBC loads: a test key for each (a
        // clean clone has none of its own).
        let keys: Vec<String> = s
            .bus
            .secoc
            .keys()
            .map(|m| format!("bus.secoc.{m}.key_file=\"{}\"", test_key().display()))
            .collect();
        let s = Scenario::load(&path, &keys).unwrap();
        let mut ov = keys.clone();
        ov.extend([
            "sim.integrator=\"rk4\"".to_string(),
            "sim.substep_hz=20000".to_string(),
        ]);
        let reference = Scenario::load(&path, &ov).unwrap();
        let ((fast, fast_flags), (slow, slow_flags)) = (summary(&s), summary(&reference));
        // Flags (diverged, idle held, stable...), names and warnings: the same.
        assert_eq!(fast_flags, slow_flags, "{}", path.display());
        assert_eq!(
            fast.len(),
            slow.len(),
            "{}: the same figures",
            path.display()
        );
        let substep_s = 1.0 / s.sim.substep_hz;
        let mut worst = (0.0, String::new());
        for ((k, x), (k2, r)) in fast.iter().zip(&slow) {
            assert_eq!(k, k2);
            if about_the_run(k) {
                continue;
            }
            let mut tol = 0.01 * r.abs();
            if k.contains("_fraction_") {
                tol = tol.max(1.0 / 500.0 + 1e-12);
            }
            if k.rsplit('.')
                .next()
                .is_some_and(|leaf| leaf.starts_with("t_"))
            {
                tol = tol.max(substep_s + 1e-12);
            }
            let err = (x - r).abs();
            assert!(
                err <= tol.max(1e-12),
                "{}: {k} = {x} against {r} on the reference (tolerance {tol})",
                path.display()
            );
            if r.abs() > 1e-9 && err / r.abs() > worst.0 {
                worst = (err / r.abs(), k.clone());
            }
        }
        eprintln!(
            "{}: worst {:.3} % ({})",
            path.display(),
            100.0 * worst.0,
            worst.1
        );
        checked.push(path);
    }
    // The shipped scenarios that must be on it: the engine start and what builds on it.
    for must in ["config/engine-start.toml", "config/vendor-inverter.toml"] {
        assert!(
            checked.iter().any(|p| p == Path::new(must)),
            "{must} runs on the exact integrator"
        );
    }
}

/// The exact integrator refuses the slip belt, naming the key and what to set.
#[test]
fn the_slip_belt_with_the_exact_integrator_is_refused_at_load() {
    let err = Scenario::load(
        Path::new("config/engine-start.toml"),
        &["belt.model=\"slip\"".to_string()],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("sim.integrator"), "{err}");
    assert!(err.contains("rk4"), "{err}");
    // And RK4 keeps its 10 kHz floor.
    let err = Scenario::load(
        Path::new("config/engine-start.toml"),
        &["sim.integrator=\"rk4\"".to_string()],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("sim.substep_hz"), "{err}");
}
