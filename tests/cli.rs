//! The binary as a user meets it: outputs of `sim`, and bad configuration → exit 2 with the
//! file and key named, never a panic.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bsg-hil"))
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bsg-hil-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn fails_with_2(args: &[&str], must_contain: &[&str]) {
    let out = bin().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "args {args:?}: stderr {err}");
    assert!(!err.contains("panicked"), "{err}");
    for m in must_contain {
        assert!(err.contains(m), "stderr lacks {m:?}: {err}");
    }
}

#[test]
fn bad_config_exits_2_naming_file_and_key() {
    let cfg = "config/engine-start.toml";
    fails_with_2(
        &["sim", cfg, "--set", "ecu.bogus=1"],
        &[cfg, "bogus", "unknown field"],
    );
    fails_with_2(
        &["sim", cfg, "--set", "ecu.cycle_s=fast"],
        &[cfg, "ecu.cycle_s"],
    );
    fails_with_2(
        &["sim", cfg, "--set", "bsg.inertia_kg_m2=-0.003"],
        &["bsg.inertia_kg_m2", "> 0"],
    );
    fails_with_2(
        &["sim", cfg, "--set", "sim.substep_hz=1000"],
        &["sim.substep_hz"],
    );
    fails_with_2(&["sim", cfg, "--set", "noequals"], &["key=value"]);
    fails_with_2(
        &["sim", "config/does-not-exist.toml"],
        &["does-not-exist.toml", "cannot read"],
    );
    let d = tmpdir("syntax");
    let bad = d.join("bad.toml");
    std::fs::write(&bad, "[scenario\nname = 1\n").unwrap();
    fails_with_2(
        &["sim", bad.to_str().unwrap()],
        &["bad.toml", "TOML syntax", "line 1"],
    );
    let missing = d.join("missing.toml");
    std::fs::write(&missing, "include = \"../../nowhere.toml\"\n").unwrap();
    fails_with_2(&["sim", missing.to_str().unwrap()], &["nowhere.toml"]);
    let cyc = d.join("cycle.toml");
    std::fs::write(&cyc, "include = \"cycle.toml\"\n").unwrap();
    fails_with_2(&["sim", cyc.to_str().unwrap()], &["include", "nested"]);
}

#[test]
fn sim_writes_trace_summary_and_plots() {
    let d = tmpdir("sim");
    let out = bin()
        .args([
            "sim",
            "config/engine-start.toml",
            "--tuning",
            "both",
            "--set",
            "scenario.duration_s=0.5",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for k in ["stiff", "active-damping"] {
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(k).join("summary.json")).unwrap())
                .unwrap();
        for key in [
            "omega0_rad_s",
            "omega02_rad_s",
            "t_750rpm_s",
            "start_vibration_nm",
            "residual_vibration_nm",
            "realtime_factor",
        ] {
            assert!(s.get(key).is_some(), "{k}: missing {key}");
        }
        assert_eq!(s["tuning"]["kind"], k);
        for key in ["kc_nms_rad", "tc_s", "t_sigma_s"] {
            assert!(
                s["tuning"][key].as_f64().is_some(),
                "{k}: missing tuning.{key}"
            );
        }
        // --set reached the run.
        assert!((s["simulated_s"].as_f64().unwrap() - 0.5).abs() < 1e-6);
        let csv = std::fs::read_to_string(d.join(k).join("trace.csv")).unwrap();
        let mut lines = csv.lines();
        let header = lines.next().unwrap();
        assert!(header.starts_with("t_s,") && header.contains("belt_torque_nm"));
        assert_eq!(lines.count(), 1000, "0.5 s at 0.5 ms");
        let svg = std::fs::read_to_string(d.join(k).join("plot.svg")).unwrap();
        assert!(svg.contains("<svg") && svg.contains("belt torque"));
    }
    let cmp: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("comparison.json")).unwrap()).unwrap();
    assert!(cmp["start_vibration_ratio_stiff_over_ad"]
        .as_f64()
        .is_some());
    assert!(d.join("comparison.svg").exists());
}
