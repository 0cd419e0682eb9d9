//! The binary as a user meets it: outputs of `sim`, and bad configuration → exit 2 with the
//! file and key named, never a panic.

use std::path::{Path, PathBuf};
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

/// Runs `cmd`, asserts its exit code and that it did not panic; its stderr.
fn stderr_of(code: i32, cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(code), "{cmd:?}: stderr {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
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
        &["bsg.inertia_kg_m2", "outside [1e-5, 1]"],
    );
    fails_with_2(
        &["sim", cfg, "--set", "sim.substep_hz=500"],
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

#[test]
fn dbc_check_decode_encode_as_a_user_meets_them() {
    let ok = bin()
        .args(["dbc", "check", "dbc/bsg_p0.dbc"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success());
    assert!(text.contains("ECU_TorqueReq") && text.contains("1 ms") && text.contains("bus load"));
    // Encode then decode: the same physical values, a valid CRC.
    let enc = bin()
        .args([
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "ECU_TorqueReq",
            "TorqueReq=12.5",
            "OpMode=TorqueControl",
            "Enable=1",
            "Counter=3",
        ])
        .output()
        .unwrap();
    assert!(
        enc.status.success(),
        "{}",
        String::from_utf8_lossy(&enc.stderr)
    );
    let frame = String::from_utf8_lossy(&enc.stdout).trim().to_string();
    assert!(frame.starts_with("100#"), "{frame}");
    let dec = bin()
        .args(["dbc", "decode", "--dbc", "dbc/bsg_p0.dbc", &frame])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&dec.stdout).unwrap();
    assert_eq!(v["message"], "ECU_TorqueReq");
    assert_eq!(v["signals"]["TorqueReq"], 12.5);
    assert_eq!(v["signals"]["Counter"], 3.0);
    assert_eq!(v["labels"]["OpMode"], "TorqueControl");
    assert_eq!(v["e2e_crc_ok"], true);
    // Out of range on encode: exit 2 naming the signal and the range.
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "ECU_TorqueReq",
            "TorqueReq=250",
        ],
        &["ECU_TorqueReq.TorqueReq", "outside the DBC range"],
    );
    fails_with_2(
        &["dbc", "encode", "--dbc", "dbc/bsg_p0.dbc", "NoSuchMessage"],
        &["NoSuchMessage"],
    );
    // A value the DBC cannot carry exactly is refused, never rounded to another meaning.
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "ECU_TorqueReq",
            "OpMode=2.5",
        ],
        &[
            "ECU_TorqueReq.OpMode: 2.5 is not a whole number",
            "nearest values are 2 and 3",
        ],
    );
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "ECU_TorqueReq",
            "Enable=1",
            "OpMode=3.0000001",
        ],
        &["OpMode: 3.0000001 is not a whole number"],
    );
    // A code the value table does not have: refused, unless --raw (a receiver's answer to it is
    // what a fault test wants to see).
    let j1939 = [
        "dbc",
        "encode",
        "--dbc",
        "tests/dbc/foreign_j1939.dbc",
        "EEC1",
        "StarterMode=5",
    ];
    fails_with_2(
        &j1939,
        &[
            "EEC1.StarterMode: 5 is no code of its value table",
            "15=not available",
        ],
    );
    let raw = bin().args(j1939).arg("--raw").output().unwrap();
    assert!(raw.status.success());
    // A scaled physical signal takes the nearest step and says so.
    let enc = bin()
        .args([
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "ECU_TorqueReq",
            "TorqueReq=12.344",
        ])
        .output()
        .unwrap();
    assert!(enc.status.success());
    assert!(String::from_utf8_lossy(&enc.stderr).contains("TorqueReq = 12.344 sent as 12.34"));
    // Bad input lines of a stream are skipped and counted; --strict stops at the first.
    let dec = bin()
        .args([
            "dbc",
            "decode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "not-a-frame",
            "100#00000000",
            "also#bad",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&dec.stderr);
    assert!(dec.status.success(), "{err}");
    assert_eq!(String::from_utf8_lossy(&dec.stdout).lines().count(), 1);
    assert!(
        err.contains("argument 1 (`not-a-frame`) skipped")
            && err.contains("1 frames decoded, 2 arguments skipped"),
        "{err}"
    );
    fails_with_2(
        &[
            "dbc",
            "decode",
            "--strict",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "100#00000000",
            "not-a-frame",
        ],
        &["argument 2", "not a CAN frame"],
    );
    // Unknown IDs and wrong DLCs are reported per frame, not fatal.
    let dec = bin()
        .args([
            "dbc",
            "decode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "555#00",
            "100#0000",
        ])
        .output()
        .unwrap();
    assert!(dec.status.success());
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&dec.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines[0]["error"], "ID not in the DBC");
    assert!(lines[1]["error"].as_str().unwrap().contains("DLC 2"));
}

/// `dbc encode` refuses what it would otherwise send other than asked: a signal given twice, a
/// multiplexed signal its switch value does not select, an integer beyond f64's 53 bits.
#[test]
fn dbc_encode_refuses_what_it_would_not_send_as_given() {
    let dbc = "tests/dbc/foreign_mixed.dbc";
    for (args, needle) in [
        (
            &["Muxed", "Page=1", "P0_Voltage=1"][..],
            "Muxed.P0_Voltage is multiplexed and not selected",
        ),
        (
            &["Muxed", "Page=0", "Page=1"][..],
            "Muxed.Page: given twice",
        ),
        (
            &["Full64BE", "WholeBE=18446744073709551614"][..],
            "more significant bits than the 53",
        ),
    ] {
        let mut a = vec!["dbc", "encode", "--dbc", dbc];
        a.extend_from_slice(args);
        fails_with_2(&a, &[needle]);
    }
    // 2^53 + 2 is an f64 exactly: sent as given.
    let out = bin()
        .args([
            "dbc",
            "encode",
            "--dbc",
            dbc,
            "Full64BE",
            "WholeBE=9007199254740994",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "001#0020000000000002"
    );
    // The bench network's E2E: a checksum given is refused (it is computed; it was dropped
    // without a word), a counter taken; a value past the range is refused without first being
    // reported "sent as"; a value between steps is reported on the grid's decimals.
    let enc = |args: &[&str]| {
        let mut a = vec!["dbc", "encode", "--dbc", "dbc/bsg_p0.dbc", "ECU_TorqueReq"];
        a.extend_from_slice(args);
        bin().args(&a).output().unwrap()
    };
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "ECU_TorqueReq",
            "CRC=5",
        ],
        &["ECU_TorqueReq.CRC is computed by the message's E2E scheme"],
    );
    assert!(enc(&["Counter=3"]).status.success());
    let out = enc(&["TorqueReq=-100.005"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("outside the DBC range") && !err.contains("sent as"),
        "{err}"
    );
    let out = enc(&["TorqueReq=12.344"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("TorqueReq = 12.344 sent as 12.34 (its resolution is 0.01)"),
        "{err}"
    );
    // A message in none of a merged scenario's DBC files names them all.
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--config",
            "config/vendor-inverter.toml",
            "MCU_Comand",
        ],
        &[
            "no message `MCU_Comand` in",
            "bsg_p0.dbc + ",
            "acme_bsg48_mcu.dbc",
        ],
    );
}

#[test]
fn hostile_dbc_files_exit_2_with_file_and_line() {
    let d = tmpdir("hostile");
    let good = std::fs::read_to_string("dbc/bsg_p0.dbc").unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        (
            "truncated.dbc",
            // Cut mid-statement (a cut at a statement's end is a valid, shorter DBC).
            good.as_bytes()[..good.find("SG_ BsgSpeed").unwrap() + 10].to_vec(),
            "truncated.dbc:",
        ),
        (
            "overlap.dbc",
            good.replace("SG_ Enable : 15|1@1+", "SG_ Enable : 14|1@1+")
                .into_bytes(),
            "overlaps",
        ),
        (
            "past_end.dbc",
            good.replace("SG_ TorqueReq : 16|16@1-", "SG_ TorqueReq : 24|16@1-")
                .into_bytes(),
            "do not fit",
        ),
        (
            "attribute_typo.dbc",
            // A cycle time for an ID that is not there: the message's own would be lost.
            good.replace(
                "BA_ \"GenMsgCycleTime\" BO_ 272 1;",
                "BA_ \"GenMsgCycleTime\" BO_ 273 1;",
            )
            .into_bytes(),
            "GenMsgCycleTime for message ID 273: there is no such message",
        ),
        (
            "value_table_typo.dbc",
            format!("{good}\nVAL_ 272 InvStat 0 \"Init\" 1 \"Off\" ;\n").into_bytes(),
            "signal InvStat of message ID 272: there is no such signal",
        ),
        (
            "absurd.dbc",
            good.replace(
                "BO_ 256 ECU_TorqueReq: 4 ECU",
                "BO_ 256 ECU_TorqueReq: 99999 ECU",
            )
            .into_bytes(),
            "exceeds 64",
        ),
        (
            "garbage.dbc",
            (0..4096u32)
                .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
                .collect(),
            "garbage.dbc",
        ),
        ("empty.dbc", Vec::new(), "empty.dbc"),
    ];
    for (name, bytes, needle) in cases {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        fails_with_2(&["dbc", "check", p.to_str().unwrap()], &[needle]);
    }
    fails_with_2(
        &["dbc", "check", "dbc/bsg_p0.dbc", "no/such.dbc"],
        &["no/such.dbc", "cannot read"],
    );
}

#[test]
fn roles_that_the_dbc_cannot_serve_exit_2_naming_role_and_dbc() {
    let cfg = "config/engine-start.toml";
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.torque_request=ECU_TorqueReq.Nope",
        ],
        &["bsg_p0.dbc", "torque_request", "no signal `Nope`"],
    );
    // The bench DBC carries ±100 N m; a 150 N m machine needs a wider signal.
    fails_with_2(
        &["sim", cfg, "--set", "inverter.max_torque_nm=150"],
        &["torque_request", "cannot carry [-150, 150]"],
    );
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.inverter_mode=BENCH_Control.Command",
        ],
        &["inverter_mode", "not cyclic"],
    );
    fails_with_2(
        &["sim", cfg, "--set", "bus.dbc=nowhere.dbc"],
        &[
            "nowhere.dbc",
            "cannot read",
            "key `bus.dbc`",
            "engine-start.toml",
        ],
    );
    // A role in a message the other node sends: both would transmit INV_Status.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.torque_request=INV_Status.ActTorque",
        ],
        &[
            "INV_Status would be sent by both the ECU",
            "one message has one sender",
        ],
    );
    // One signal, two roles.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.dc_current=INV_Power.DcVoltage",
        ],
        &["dc_current", "already plays `dc_voltage`"],
    );
    // Unknown role names and required roles declared absent are refused at load.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.torque_reqest=ECU_TorqueReq.TorqueReq",
        ],
        &["bus.roles", "unknown role `torque_reqest`"],
    );
    fails_with_2(
        &["sim", cfg, "--set", "bus.roles.bsg_speed=absent"],
        &["bsg_speed", "cannot run without"],
    );
}

#[test]
fn a_message_of_no_can_fd_length_is_warned_of_and_refused_for_a_role() {
    // INV_Status at 9 bytes: cantools loads it (so `dbc check` does, with a warning), but no
    // controller sends 9 bytes: CAN FD pads it to 12 and the ECU would reject every status
    // frame for its length. A role on it is refused at load.
    let d = tmpdir("fdlen");
    let dbc = d.join("nine.dbc");
    let text = std::fs::read_to_string("dbc/bsg_p0.dbc").unwrap();
    let nine = text.replace("BO_ 272 INV_Status: 8 INV", "BO_ 272 INV_Status: 9 INV");
    assert_ne!(nine, text);
    std::fs::write(&dbc, nine).unwrap();
    let err = stderr_of(0, bin().args(["dbc", "check", dbc.to_str().unwrap()]));
    assert!(
        err.contains("INV_Status: 9 bytes is no CAN FD length"),
        "{err}"
    );
    fails_with_2(
        &[
            "sim",
            "config/engine-start.toml",
            "--set",
            &format!("bus.dbc={}", dbc.display()),
        ],
        &["INV_Status is 9 bytes, no CAN FD length"],
    );
}

#[test]
fn a_declared_range_wider_than_the_bits_is_warned_of_and_refused_where_a_role_needs_it() {
    // TorqueReq in 12 bits at 0.02 N m carries ±40.96 N m, but still declares [-100|100]: valid
    // DBC syntax, so `dbc check` passes it with a warning; the torque request role (±75 N m)
    // cannot run on it: refused at load, not found as frames that fail to encode in the run.
    let d = tmpdir("bits");
    let dbc = d.join("narrow.dbc");
    let text = std::fs::read_to_string("dbc/bsg_p0.dbc").unwrap();
    let narrow = text.replace(
        "SG_ TorqueReq : 16|16@1- (0.01,0) [-100|100]",
        "SG_ TorqueReq : 16|12@1- (0.02,0) [-100|100]",
    );
    assert_ne!(narrow, text);
    std::fs::write(&dbc, narrow).unwrap();
    let err = stderr_of(0, bin().args(["dbc", "check", dbc.to_str().unwrap()]));
    assert!(
        err.contains("ECU_TorqueReq.TorqueReq") && err.contains("wider than its 12 bits"),
        "{err}"
    );
    fails_with_2(
        &[
            "sim",
            "config/engine-start.toml",
            "--set",
            &format!("bus.dbc={}", dbc.display()),
        ],
        &[
            "torque_request",
            "12 bits",
            "carry only [-40.96",
            "wider than its bits",
        ],
    );
}

/// A vendor's mapping that cannot work is refused at load (exit 2, the file and the role named),
/// never sent as something else: codes the signal cannot carry, two modes on one code, a name
/// where a code belongs, a state the ECU could not recognise, an inverter role left bound to the
/// bench network's message.
#[test]
fn vendor_mappings_that_cannot_work_are_refused() {
    let cfg = "config/vendor-inverter.toml";
    let mode = |m: &str| {
        format!(
            "bus.roles.inverter_mode={{ signal = \"MCU_Command.MCU_ModeReq\", map = {{ {m} }} }}"
        )
    };
    for (map, needle) in [
        (
            "off = 16, standby = 2, torque = 5, fault-reset = 7",
            "outside the signal's range [0, 7]",
        ),
        (
            "off = 1.5, standby = 2, torque = 5, fault-reset = 7",
            "not a whole number",
        ),
        (
            "off = 2, standby = 2, torque = 5, fault-reset = 7",
            "share the DBC code 2",
        ),
        (
            "off = \"0\", standby = 2, torque = 5, fault-reset = 7",
            "a number",
        ),
        (
            "off = 0, standby = 2, torque = 5",
            "needs a code for `fault-reset`",
        ),
        // The DBC's VAL_ table names every mode the inverter has: 1 is none of them.
        (
            "off = 1, standby = 2, torque = 5, fault-reset = 7",
            "code 1 is not in MCU_ModeReq's value table (VAL_: 0 Off, 2 Standby",
        ),
    ] {
        fails_with_2(
            &["sim", cfg, "--set", &mode(map)],
            &[cfg, "bus.roles.inverter_mode", needle],
        );
    }
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.inverter_state={ signal = \"MCU_Status1.MCU_OpState\", map = { 0 = \"init\", 1 = \"disabled\", 3 = \"ready\", 4 = \"torque-control\" } }",
        ],
        &["inverter_state", "needs a code for `fault`"],
    );
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.dc_voltage=INV_Power.DcVoltage",
        ],
        &[
            "dc_voltage",
            "the inverter's roles are in",
            "acme_bsg48_mcu.dbc",
        ],
    );
    // Without a map the bench's own codes would go out: the VAL_ table has no torque = 1.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.inverter_mode=\"MCU_Command.MCU_ModeReq\"",
        ],
        &[
            "inverter_mode",
            "no `map`: the bench's own code 1 for `standby` would be used",
            "give a `map`",
        ],
    );
    // Without a map, scale and offset convert the bench's codes: checked as converted (4..8
    // has no 5 in MCU_OpState's table), and a conversion the table holds is accepted.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.inverter_state={ signal = \"MCU_Status1.MCU_OpState\", offset = 4 }",
        ],
        &[
            "inverter_state",
            "code 1 for `disabled` would be used (as 5, by the role's scale and offset)",
        ],
    );
    // On a signal without a value table, an offset on the state codes converts them (the run
    // starts the engine as ever; such a role was refused for a while as "scale ignored").
    let ok = bin()
        .args(["sim", "config/engine-start.toml", "--out"])
        .arg(tmpdir("state-offset"))
        .args(["--set", "bus.roles.inverter_faults=\"absent\"", "--set"])
        .arg("bus.roles.inverter_state={ signal = \"INV_Status.FaultBits\", offset = 1 }")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(
        text.contains("t_750rpm 0.1") && text.contains("idle held: true"),
        "{text}"
    );
    // `side` on a torque would divide it by the belt ratio; `scale` beside a map would be ignored.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.torque_request={ signal = \"MCU_Command.MCU_TrqCmd\", scale = -1.0, side = \"crank\" }",
        ],
        &["torque_request", "`side = \"crank\"` is for the BSG's speeds"],
    );
    // The crank speed is the crank's already.
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.crank_speed={ signal = \"ENG_Status.CrankSpeed\", side = \"crank\" }",
        ],
        &["crank_speed", "`side = \"crank\"` is for the BSG's speeds"],
    );
    fails_with_2(
        &[
            "sim",
            cfg,
            "--set",
            "bus.roles.inverter_mode={ signal = \"MCU_Command.MCU_ModeReq\", scale = 2.0, map = { off = 0, standby = 2, torque = 5, fault-reset = 7 } }",
        ],
        &["inverter_mode", "with a `map`, `scale` and `offset` do not apply"],
    );
    // A speed limit the signal cannot carry (0..30000 rpm) would be clamped on every frame.
    fails_with_2(
        &["sim", cfg, "--set", "envelope.max_bsg_speed_rpm=40000"],
        &["speed_limit", "cannot carry [40000, 40000] rpm"],
    );
    // Arming that could never succeed: 20 cycles of 10 ms do not fit in 0.1 s.
    fails_with_2(
        &["sim", cfg, "--set", "arming.timeout_s=0.1"],
        &[cfg, "arming.timeout_s", "arming could never succeed"],
    );
    // The bench checks it all before it starts anything (no bus needed to be refused).
    fails_with_2(
        &[
            "bench",
            cfg,
            "--iface",
            "nosuchcan9",
            "--set",
            &mode("off = 16, standby = 2, torque = 5, fault-reset = 7"),
        ],
        &["outside the signal's range"],
    );
}

/// The keys of the release strategies, the assumed plant and the inverter's extras: bad values
/// and combinations that cannot work are refused at load, naming the key.
#[test]
fn release_assumed_and_inverter_keys_are_checked() {
    let cfg = "config/engine-start.toml";
    let bad: &[(&[&str], &[&str])] = &[
        (&["ecu.release.bogus=1"], &["bogus", "unknown field"]),
        (&["ecu.release.ramp_s=-1"], &["ecu.release.ramp_s"]),
        (
            &["ecu.release.idle_damping_zeta=5"],
            &["ecu.release.idle_damping_zeta"],
        ),
        (
            &["ecu.assumed.belt_stiffness_n_m=0"],
            &["ecu.assumed.belt_stiffness_n_m"],
        ),
        (
            &["ecu.assumed.dead_time_s=10"],
            &["ecu.assumed.dead_time_s"],
        ),
        (&["ecu.assumed.typo=1"], &["typo", "unknown field"]),
        (
            &["inverter.dead_time_s=0.00002"],
            &["inverter.dead_time_s", "whole number"],
        ),
        (
            &["inverter.torque_slew_nm_s=0"],
            &["inverter.torque_slew_nm_s"],
        ),
        (
            &["inverter.dc_link.ocv_v=50"],
            &["inverter.dc_link", "missing field"],
        ),
        (&["ecu.loop_delay_s=100"], &["ecu.loop_delay_s"]),
    ];
    for (sets, want) in bad {
        let mut args = vec!["sim", cfg];
        for s in *sets {
            args.extend(["--set", s]);
        }
        fails_with_2(&args, want);
    }
    // A damper on the vendor's 10 ms loop would excite the belt mode: refused.
    fails_with_2(
        &[
            "sim",
            "config/vendor-inverter.toml",
            "--set",
            "ecu.release.idle_damping_zeta=0.3",
        ],
        &["ecu.release.idle_damping_zeta", "lags"],
    );
    // With a car the drive logic takes over at the release.
    fails_with_2(
        &[
            "sim",
            "config/launch.toml",
            "--set",
            "ecu.release.ramp_s=0.5",
        ],
        &["ecu.release", "ecu.hybrid.belt_damping_zeta"],
    );
}

#[test]
fn the_printed_scenario_loads_again_from_anywhere_and_bad_roles_are_refused() {
    // README: `bsg-hil config` prints the scenario as it will run, validated, and its output
    // loads again as a scenario. Saved in another directory (the DBC and key paths would
    // otherwise resolve against it), the printed file gives the same printout.
    let d = tmpdir("printed");
    // The authenticated scenario reads its key (made on first use, as the python tests do).
    if !std::path::Path::new("target/keys/bench.key").exists() {
        let k = bin()
            .args(["keygen", "target/keys/bench.key"])
            .output()
            .unwrap();
        assert!(k.status.success(), "{}", String::from_utf8_lossy(&k.stderr));
    }
    for cfg in ["config/engine-start.toml", "config/engine-start-secoc.toml"] {
        let out = bin().args(["config", cfg]).output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let f = d.join("printed.toml");
        std::fs::write(&f, &out.stdout).unwrap();
        let again = bin()
            .args(["config", f.to_str().unwrap()])
            .current_dir(std::env::temp_dir())
            .output()
            .unwrap();
        assert_eq!(
            again.status.code(),
            Some(0),
            "{cfg}: {}",
            String::from_utf8_lossy(&again.stderr)
        );
        assert_eq!(
            String::from_utf8_lossy(&again.stdout),
            String::from_utf8_lossy(&out.stdout),
            "{cfg}"
        );
    }
    // What sim refuses, config refuses too (it is the check a user runs first).
    fails_with_2(
        &[
            "config",
            "config/engine-start.toml",
            "--set",
            "bus.roles.torque_request=ECU_TorqueReq.Nope",
        ],
        &["torque_request", "no signal `Nope`"],
    );
}

#[test]
fn a_fault_scenario_that_never_acts_fails_the_run() {
    // tests/faults/bad-crc.toml corrupts ECU_TorqueReq; on the vendor inverter's bus the ECU
    // sends the vendor's request message instead, so the fault has no frame to act on. Found
    // before the run (exit 2, file, fault and key named; it passed with exit 0 and "0 events"
    // once, then failed only after the run). On the bench's own bus it acts and the run passes.
    let d = tmpdir("inert");
    let sim = |cfg: &str, faults: &Path, out: &str, code: i32| {
        stderr_of(
            code,
            bin()
                .args(["sim", cfg, "--faults"])
                .arg(faults)
                .arg("--out")
                .arg(d.join(out)),
        )
    };
    let bad_crc = Path::new("tests/faults/bad-crc.toml");
    let err = sim("config/vendor-inverter.toml", bad_crc, "vendor", 2);
    assert!(
        err.contains(
            "bad-crc.toml: fault 0 (bad_crc): key 'message': ECU_TorqueReq is sent by neither node"
        ),
        "{err}"
    );
    sim("config/engine-start.toml", bad_crc, "bench", 0);
    // A direction that never carries the message, and a start after the run's end.
    for (text, needle) in [
        (
            "[[fault]]\nkind = \"drop\"\nmessage = \"INV_Status\"\ndirection = \"a_to_b\"\nat_s = 0.1\n",
            "fault 0 (drop): key 'direction': INV_Status is sent by the plant (side B, b_to_a)",
        ),
        (
            "[[fault]]\nkind = \"replay\"\nmessage = \"INV_Status\"\ndirection = \"to_b\"\nat_s = 0.1\n",
            "fault 0 (replay): key 'direction': INV_Status is sent by the plant",
        ),
        (
            "[[fault]]\nkind = \"drop\"\nmessage = \"INV_Status\"\nat_s = 5\n",
            "fault 0 (drop): key 'at_s': 5 s is at or after the end of the run (scenario.duration_s = 0.8 s)",
        ),

    ] {
        let f = d.join("never.toml");
        std::fs::write(&f, text).unwrap();
        let err = sim("config/engine-start.toml", &f, "never", 2);
        assert!(err.contains(needle), "{err}");
    }
    // Injectors send frames of their own: any direction, any message.
    let f = d.join("inject.toml");
    std::fs::write(
        &f,
        "[[fault]]\nkind = \"inject\"\nmessage = \"INV_Status\"\ndirection = \"to_a\"\nat_s = 0.1\n",
    )
    .unwrap();
    sim("config/engine-start.toml", &f, "inject", 0);
}

#[test]
fn a_counter_jump_of_a_whole_turn_is_refused() {
    // AUTOSAR profile 1 counts 0..14: a jump of 15 lands on the counter it started from and
    // changes nothing (a campaign drew such jumps on narrow vendor counters and reported the
    // "undetected" fault as a disagreement). Refused at load, naming the key and the modulus.
    let d = tmpdir("jump");
    let f = d.join("jump15.toml");
    std::fs::write(
        &f,
        "[[fault]]\nkind = \"counter_jump\"\nmessage = \"ECU_TorqueReq\"\ndirection = \"a_to_b\"\nat_s = 0.1\njump = 15\n",
    )
    .unwrap();
    fails_with_2(
        &[
            "sim",
            "config/engine-start.toml",
            "--set",
            "bus.e2e.ECU_TorqueReq={scheme=\"autosar-p1\", counter=\"Counter\", checksum=\"CRC\", data_id=4352}",
            "--faults",
            f.to_str().unwrap(),
        ],
        &["jump15.toml", "key 'jump'", "modulo 15", "give 1 to 14"],
    );
}

#[test]
fn a_tuning_short_of_its_required_margin_is_warned_of() {
    // The vendor's 10 ms loop: the fit to the loop finds 0.019 of margin at best (gain factor
    // 0.158 on its grid); asked for 0.05 it used to say nothing, and arming on the bench then
    // refused the tuning. At the shipped 0.01 nothing is said.
    let d = tmpdir("margin");
    let warned = |set: &[&str], out: &str| -> bool {
        let o = bin()
            .args(["sim", "config/vendor-inverter.toml", "--out"])
            .arg(d.join(out))
            .args(set)
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let s = std::fs::read_to_string(d.join(out).join("summary.json")).unwrap();
        s.contains("below ecu.min_stability_margin")
    };
    assert!(warned(&["--set", "ecu.min_stability_margin=0.05"], "m05"));
    assert!(!warned(&[], "m-default"));
}

#[test]
fn small_input_errors_say_what_and_where() {
    // Found by a new user: each exits 2 and names the file that is wrong.
    let d = tmpdir("small");
    let inc = d.join("includes-a-missing-file.toml");
    std::fs::write(&inc, "include = \"not-there.toml\"\n").unwrap();
    fails_with_2(
        &["sim", inc.to_str().unwrap()],
        &[
            "includes-a-missing-file.toml: key `include`",
            "not-there.toml: cannot read",
        ],
    );
    let missing = d.join("no-faults.toml");
    let out = bin()
        .args([
            "sim",
            "config/engine-start.toml",
            "--faults",
            missing.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("no-faults.toml: cannot read") && !err.contains("key '-'"),
        "{err}"
    );
    fails_with_2(
        &[
            "campaign",
            "config/engine-start.toml",
            "--max-faults",
            "0",
            "--count",
            "3",
        ],
        &["--max-faults 0: 1 to 1000"],
    );
    // Bounded: a million used to draw a scenario that filled gigabytes before it ran.
    fails_with_2(
        &[
            "campaign",
            "config/engine-start.toml",
            "--max-faults",
            "1000000",
            "--count",
            "3",
        ],
        &["--max-faults 1000000: 1 to 1000"],
    );
    fails_with_2(
        &[
            "dbc",
            "decode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "config/engine-start.toml",
        ],
        &[
            "config/engine-start.toml is a file, not a frame",
            "on stdin",
        ],
    );
}

#[test]
fn an_autosar_profile_2_counter_is_4_bits() {
    // Profile 2 counts 0..15 with one data ID each; an 8-bit counter was accepted and ran past
    // the list. Refused at load, as profile 1's.
    let d = tmpdir("p2");
    let dbc = d.join("p2-wide.dbc");
    let text = std::fs::read_to_string("tests/dbc/e2e_schemes.dbc").unwrap();
    let (head, tail) = text.split_at(text.find("BO_ 2565867520 P2:").unwrap());
    let wide = format!(
        "{head}{}",
        tail.replacen(
            "SG_ Cnt : 8|4@1+ (1,0) [0|15]",
            "SG_ Cnt : 8|8@1+ (1,0) [0|255]",
            1
        )
    );
    assert_ne!(wide, text);
    std::fs::write(&dbc, wide).unwrap();
    fails_with_2(
        &[
            "config",
            "tests/dbc/e2e_schemes.toml",
            "--set",
            &format!("bus.dbc={}", dbc.display()),
        ],
        &["bus.e2e.P2.counter", "profile 2's counter is 4 bits"],
    );
}

/// `dbc encode` writes the counter as given, so a value the scheme never sends (profile 1
/// counts 0..14) is refused, naming the signal and the range, instead of becoming 0; 14 encodes.
#[test]
fn dbc_encode_refuses_a_counter_its_scheme_never_sends() {
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--config",
            "tests/dbc/e2e_schemes.toml",
            "P1",
            "Cnt=15",
        ],
        &["P1.Cnt: 15 is no counter value", "(0..14)"],
    );
    stderr_of(
        0,
        bin().args([
            "dbc",
            "encode",
            "--config",
            "tests/dbc/e2e_schemes.toml",
            "P1",
            "Cnt=14",
        ]),
    );
}

/// A UDP multicast bus of this test process's own (`base` keeps two tests apart) and `bsg-hil
/// ecu` on it with the engine start.
fn ecu_on_udp(base: u16) -> (String, impl Fn() -> Command) {
    let port = base + (std::process::id() % 20000) as u16;
    let bus = format!("udp:239.74.163.2:{port}");
    let b = bus.clone();
    (bus, move || {
        let mut c = bin();
        c.args(["ecu", "--config", "config/engine-start.toml", "--iface", &b]);
        c
    })
}

/// `--arm` on a bus nothing answers: arming neither succeeds nor, with `arming.timeout_s` beyond
/// the run, times out; the run must not end "done" unarmed (exit 0), and a refusal names the
/// preconditions it lacked. Over a UDP multicast bus of its own (skipped where the host routes
/// no multicast).
#[test]
fn a_run_that_ends_unarmed_after_arm_fails_naming_the_preconditions() {
    let (bus, ecu) = ecu_on_udp(41000);
    let out = tmpdir("ended-unarmed");
    let run = |timeout: &str| {
        ecu()
            .args([
                "--require-arming",
                "--arm",
                "--confirm",
                &bus,
                "--duration-s",
                "0.3",
            ])
            .args(["--set", &format!("arming.timeout_s={timeout}"), "--out"])
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = run("3");
    let err = String::from_utf8_lossy(&o.stderr);
    // Exit 2 is an error at start-up: here only the bus failing to open.
    if o.status.code() == Some(2) {
        eprintln!("skipped: the UDP multicast bus does not open here: {err}");
        return;
    }
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the run ended before the ECU armed") && err.contains("engine-status (0)"),
        "{err}"
    );
    let o = run("0.1");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("`disarmed` (preconditions-not-met: ") && err.contains("status-at-cycle (0)"),
        "{err}"
    );
}

/// An envelope that cannot act as named is warned of: a torque limit above the inverter's
/// (never acts), an overspeed cut below the start's own BSG speed (the torque cycles at it).
#[test]
fn an_envelope_that_cannot_act_as_named_is_warned_of() {
    let out = tmpdir("envelope-warnings");
    let run = |sets: &[&str]| {
        let mut c = bin();
        c.args(["sim", "config/vendor-inverter.toml", "--out"])
            .arg(&out);
        for s in sets {
            c.args(["--set", s]);
        }
        let o = c.output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{o:?}");
        // The run's line and its warnings go to stdout.
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let text = run(&[
        "envelope.max_torque_nm=500",
        "envelope.max_bsg_speed_rpm=1500",
    ]);
    assert!(
        text.contains("envelope.max_torque_nm = 500 N m is above inverter.max_torque_nm = 75"),
        "{text}"
    );
    assert!(
        text.contains("envelope.max_bsg_speed_rpm = 1500 rpm is below the start's own BSG speed"),
        "{text}"
    );
    assert!(!run(&[]).contains("envelope."));
}

/// `--start-from-stdin` takes `START_NS [END_NS]` (CLOCK_MONOTONIC): with an end, the process
/// runs to that instant, not for its scenario's duration from a start that came late (a
/// restarted ECU that outlived the plant timed its status out). An end before the start is
/// refused. Over a UDP multicast bus (skipped where it does not open).
#[test]
fn a_start_from_stdin_may_carry_the_end() {
    use std::io::{BufRead, BufReader, Write};
    let (_, ecu) = ecu_on_udp(42000);
    let out = tmpdir("start-end");
    let now_ns = || {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: a valid timespec to write into.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        ts.tv_sec * 1_000_000_000 + ts.tv_nsec
    };
    let run = |line: &dyn Fn() -> String| {
        let mut c = ecu()
            .args(["--start-from-stdin", "--out"])
            .arg(&out)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        BufReader::new(c.stdout.take().unwrap())
            .read_line(&mut first)
            .unwrap();
        if first.trim() == "READY" {
            writeln!(c.stdin.take().unwrap(), "{}", line()).unwrap();
        }
        let o = c.wait_with_output().unwrap();
        (
            first,
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (first, code, err) = run(&|| {
        let t0 = now_ns() + 50_000_000;
        format!("{t0} {}", t0 + 200_000_000)
    });
    if first.trim() != "READY" {
        eprintln!("skipped: the UDP multicast bus does not open here: {err}");
        return;
    }
    assert_eq!(code, Some(0), "{err}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ecu-report.json")).unwrap())
            .unwrap();
    // The last cycle within one of the end (the scenario's own duration is 0.8 s).
    let last = rep["last_t_s"].as_f64().unwrap();
    assert!((last - 0.2).abs() <= 0.0015, "{last}");
    let (_, code, err) = run(&|| {
        let t0 = now_ns() + 50_000_000;
        format!("{t0} {}", t0 - 1)
    });
    assert_ne!(code, Some(0), "{err}");
}

/// A failed engine start (the crank not running within `ecu.start.timeout_s`) ends the run's
/// purpose with its own reaction (torque 0, fuel off); the ECU process warns of it at the
/// default log level (it was a debug-level state change, invisible). Native, over UDP
/// multicast.
#[test]
fn a_failed_start_is_warned_of() {
    let port = 42000 + (std::process::id() % 20000) as u16;
    let out = tmpdir("start-failed");
    let o = bin()
        .args([
            "bench",
            "config/engine-start.toml",
            "--iface",
            &format!("udp:239.74.163.2:{port}"),
            "--set",
            "ecu.start.timeout_s=0.05",
            "--out",
        ])
        .arg(&out)
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("the engine start failed") && err.contains("start-failed"),
        "{err}"
    );
}

/// `sim --bench` times the fault-free run: a fault scenario or bus log it would ignore is
/// refused, and a fault scenario's TOML syntax error names its line and column.
#[test]
fn bench_refuses_what_it_would_ignore_and_fault_syntax_errors_have_a_line() {
    fails_with_2(
        &[
            "sim",
            "config/engine-start.toml",
            "--bench",
            "1",
            "--faults",
            "tests/faults/bad-crc.toml",
        ],
        &["--faults does not apply"],
    );
    let dir = tmpdir("fault-syntax");
    let f = dir.join("bad.toml");
    std::fs::write(
        &f,
        "[[fault]]\nkind = \"drop\"\nmessage = INV_Status\nat_s = 0.1\n",
    )
    .unwrap();
    fails_with_2(
        &[
            "sim",
            "config/engine-start.toml",
            "--faults",
            f.to_str().unwrap(),
            "--out",
            dir.join("o").to_str().unwrap(),
        ],
        &["bad.toml: TOML syntax error at line 3, column 11"],
    );
}

/// Both stdout and stderr into a pipe whose reader has gone (`2>&1 | head -1`), with debug
/// logging so stderr is written in the loop: exit 1 (the output closed), not a panic's 101,
/// and no campaign scenario taken for a disagreement because its log could not be written.
#[test]
fn a_closed_stdout_and_stderr_is_exit_1_not_a_panic() {
    use std::os::fd::{FromRawFd, OwnedFd};
    let dir = tmpdir("closed-pipes");
    for args in [
        vec![
            "sim",
            "config/engine-start.toml",
            "--faults",
            "tests/faults/bad-crc.toml",
        ],
        vec![
            "campaign",
            "config/engine-start.toml",
            "--count",
            "3",
            "--jobs",
            "1",
        ],
    ] {
        let mut fds = [0; 2];
        // SAFETY: pipe(2) fills two new descriptors; each is owned once below.
        assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
        let (read, write) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
        drop(read); // the reader is gone before the first line
        let out = dir.join(args[0]);
        let status = bin()
            .args(&args)
            .arg("--out")
            .arg(&out)
            .env("RUST_LOG", "debug")
            .stdout(write.try_clone().unwrap())
            .stderr(write)
            .status()
            .unwrap();
        assert_eq!(status.code(), Some(1), "{args:?}");
        if args[0] == "campaign" {
            let seeds = std::fs::read_dir(&out)
                .unwrap()
                .filter(|e| {
                    e.as_ref()
                        .unwrap()
                        .file_name()
                        .to_string_lossy()
                        .starts_with("seed-")
                })
                .count();
            assert_eq!(seeds, 0, "no scenario disagreed");
        }
    }
}

/// An interface that does not open fails the ECU before the operator is asked to arm it, and
/// before "armed by the operator" is logged (it was logged first, then the open failed).
#[test]
fn an_interface_that_does_not_open_fails_before_arming() {
    let iface = "nosuchcan7";
    if Path::new("/sys/class/net").join(iface).exists() {
        eprintln!("skipped: {iface} exists here");
        return;
    }
    let out = bin()
        .args([
            "ecu",
            "--config",
            "config/vendor-inverter.toml",
            "--iface",
            iface,
        ])
        .args(["--arm", "--confirm", iface, "--duration-s", "1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains(&format!("cannot open CAN interface {iface}")),
        "{err}"
    );
    assert!(!err.contains("armed by the operator"), "{err}");
}

/// `dbc encode` takes integers as the manuals write fault bits: hexadecimal and binary give the
/// frame the decimal gives (bits checked by hand: 0x81 in byte 6 of INV_Status); a bad digit is
/// refused naming the forms it takes.
#[test]
fn dbc_encode_takes_hex_and_binary_integers() {
    let encode = |v: &str| {
        let out = bin()
            .args(["dbc", "encode", "--dbc", "dbc/bsg_p0.dbc", "INV_Status"])
            .arg(format!("FaultBits={v}"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{v}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap().trim().to_string()
    };
    let dec = encode("129");
    assert_eq!(&dec[4..], "2100000000008100");
    assert_eq!(encode("0x81"), dec);
    assert_eq!(encode("0b1000_0001"), dec);
    fails_with_2(
        &[
            "dbc",
            "encode",
            "--dbc",
            "dbc/bsg_p0.dbc",
            "INV_Status",
            "FaultBits=0xZZ",
        ],
        &["0x hexadecimal or 0b binary"],
    );
}
