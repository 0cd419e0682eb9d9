"""Fault campaigns through the python-can gateway (marked `vcan`: run in tools/vcan-vm).

Topology: ECU on vcan0, plant on vcan1, `bsghil_tools.gateway` forwarding between them and
applying the scenario in tests/faults/<name>.toml. Each test asserts the reaction from the
processes' JSON reports and from the recorded bus log (cantools decodes it), and that every
rejection the processes counted is explained by a fault the gateway logged (no unexplained
rejection, none missed).

Counter arithmetic with the default max_delta_counter = 1: a frame whose counter cannot be
trusted (bad CRC, wrong DLC) or that is lost leaves a gap, so the next good frame is rejected as a
counter jump too; a jumped counter makes the monitor resync to it, so the next good frame jumps
back (a second rejection); an out-of-range value has a good counter (no consequence).
"""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys

import cantools
import pytest
from conftest import communicate, kill_tree, read_line, run, stop_and_read, wait

IFACE_A = os.environ.get("BSG_HIL_VCAN", "")
IFACE_B = "vcan1"
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(
        not IFACE_A or not os.path.exists(f"/sys/class/net/{IFACE_A}") or not os.path.exists(f"/sys/class/net/{IFACE_B}"),
        reason="needs vcan0 and vcan1: run tools/vcan-vm tools/test-can",
    ),
]

TIMEOUT_S = 0.005
CYCLE_S = 0.001
RESULTS = []


def run_scenario(bsg_hil, root, name, bench_args=(), secoc=False):
    """Runs the bench across the gateway with tests/faults/<name>.toml; with ``secoc`` the
    authenticated variant (config/engine-start-secoc.toml, dbc/bsg_p0_secoc.dbc)."""
    dbc = "dbc/bsg_p0_secoc.dbc" if secoc else "dbc/bsg_p0.dbc"
    config = "config/engine-start-secoc.toml" if secoc else "config/engine-start.toml"
    if secoc and not (root / "target" / "keys" / "bench.key").exists():
        subprocess.run([str(bsg_hil), "keygen", "target/keys/bench.key"], cwd=root, check=True)
    out = root / "target" / "can-tests" / "faults" / (name + ("-secoc" if secoc else ""))
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    scenario = root / "tests" / "faults" / f"{name}.toml" if name != "passthrough" else None
    if scenario is None:
        scenario = out / "none.toml"
        scenario.write_text("")
    # The gateway's --duration-s is guest time, which runs ahead of the host's (conftest): a run
    # takes some 500 guest seconds. It only bounds a gateway left behind; SIGINT ends it.
    gw = subprocess.Popen(
        [sys.executable, "-m", "bsghil_tools.gateway", "--a", IFACE_A, "--b", IFACE_B, "--dbc", dbc,
         "--scenario", str(scenario), "--log", str(out / "faults.jsonl"), "--duration-s", "3600",
         "--summary", str(out / "gateway.json")],
        cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert read_line(gw, 300).strip() == "READY", stop_and_read(gw)
        bench = run(
            [str(bsg_hil), "bench", config, "--iface", IFACE_A, "--plant-iface", IFACE_B,
             "--out", str(out), "--set", "bus.ecu_phase_s=0.0005", *bench_args],
            cwd=root, capture_output=True, text=True, timeout=600,
        )
        gw.send_signal(signal.SIGINT)
        wait(gw, 30)
    finally:
        # Never a gateway left forwarding into the next scenario's run.
        if gw.poll() is None:
            kill_tree(gw)
            wait(gw, 60)
    assert bench.returncode == 0, bench.stdout + bench.stderr
    # A gateway that failed mid-run voids the run: its faults did not all happen.
    assert gw.returncode == 0, stop_and_read(gw)
    faults = [json.loads(l) for l in (out / "faults.jsonl").read_text().splitlines()]
    plant = json.loads((out / "plant-report.json").read_text())
    ecu_report = out / "ecu-report.json"
    if not ecu_report.exists():  # the ECU was killed; the restarted one reports here
        ecu_report = out / "ecu-restarted" / "ecu-report.json"
    ecu = json.loads(ecu_report.read_text())
    summary = json.loads((out / "summary.json").read_text())
    db = cantools.database.load_file(root / dbc)
    log = []
    for line in (out / "candump.log").read_text().splitlines():
        ts, iface, frame = line.split()
        ident, data = frame.split("#")
        try:
            m = db.get_message_by_frame_id(int(ident, 16))
            v = m.decode(bytes.fromhex(data), decode_choices=False) if len(data) // 2 == m.length else None
        except (KeyError, ValueError, cantools.database.errors.DecodeError):
            m, v = None, None
        log.append((float(ts[1:-1]), iface, m.name if m else ident, v))
    gateway = json.loads((out / "gateway.json").read_text())
    return dict(out=out, faults=faults, plant=plant, ecu=ecu, summary=summary, log=log, gateway=gateway)


def stall_gap_s(r):
    """The longest gap between inverter statuses on the ECU's side of the bus that no fault of
    the scenario on INV_Status falls into: what a stalled VM, gateway or plant looks like to the
    ECU."""
    a = [(t, n) for t, i, n, v in r["log"] if i == IFACE_A]
    t0 = min(t for t, n in a)
    own = [t0 + f["t"] for f in r["faults"] if f.get("message") == "INV_Status"]
    t = [t for t, n in a if n == "INV_Status"]
    gaps = [b - a for a, b in zip(t, t[1:]) if not any(a - 1e-3 <= x <= b for x in own)]
    return max(gaps, default=0.0)


def assert_no_safe_entry(r):
    """The ECU stayed out of its safe state, or each entry is a loss of feedback with a stall
    behind it that no fault of the scenario explains: a gap of inverter statuses longer than the
    timeout on the ECU's side of the bus, or the ECU's own missed deadlines. (The VM stalls for a
    few cycles when the host is busy; a stall past the 5 ms timeout is a real loss of feedback,
    and the safe state is then the designed answer.)"""
    e = r["ecu"]
    if e["node"]["safe_entries"] == 0:
        return
    gap, missed = stall_gap_s(r), e["timing"]["missed_deadlines"]
    assert e["node"]["safe_reason"] == "feedback-lost", e["node"]
    assert gap > TIMEOUT_S or missed > 0, (e["node"]["safe_entries"], gap, missed)
    print(f"\nsafe entry after a stall: status gap {gap * 1e3:.1f} ms, {missed} missed deadlines")


def assert_spoof_not_applied(r):
    """From the first spoofed frame to 20 ms after the last, the inverter's torque stays what the
    genuine requests ask (about 10 N m while the speed controller holds 800 rpm), never the
    spoof's 60 N m."""
    b = [(t, v) for t, i, n, v in r["log"] if i == IFACE_B and n == "INV_Status" and v]
    t0 = min(t for t, v in b)
    t1, t2 = t0 + r["faults"][0]["t"], t0 + r["faults"][-1]["t"] + 0.02
    window = [v["ActTorque"] for t, v in b if t1 <= t <= t2]
    assert window and all(abs(x - 60) > 20 for x in window), window
    assert_no_safe_entry(r)


def rx(report, message):
    for m in report["node"]["rx"]:
        if m["message"] == message:
            return m["counts"]
    return {}


def rejected(report):
    return sum(m["rejected"] for m in report["node"]["rx"])


def note(name, fault, injected, detected, reaction_ms, ok):
    RESULTS.append((name, fault, injected, detected, reaction_ms, ok))


def safe_reaction_s(r, t_fault):
    """Time from the last inverter status the ECU saw before t_fault + ... to its first safe request."""
    a = [(t, n, v) for t, i, n, v in r["log"] if i == IFACE_A]
    t_first = min(t for t, n, v in a)
    t_abs = t_first + t_fault
    last_status = max(t for t, n, v in a if n == "INV_Status" and t <= t_abs + 1e-4)
    t_safe = next(t for t, n, v in a if n == "ECU_TorqueReq" and t > last_status and v and v["OpMode"] == 0)
    return last_status, t_safe


@pytest.fixture(scope="module")
def runs(bsg_hil, root):
    cache = {}

    def get(name, *bench_args, secoc=False):
        if (name, secoc) not in cache:
            cache[(name, secoc)] = run_scenario(bsg_hil, root, name, bench_args, secoc)
        return cache[(name, secoc)]

    return get


def test_passthrough_adds_no_rejection(runs):
    r = runs("passthrough")
    assert r["faults"] == []
    assert rejected(r["plant"]) == 0 and rejected(r["ecu"]) == 0
    assert_no_safe_entry(r)  # the gateway itself must not starve the ECU
    assert r["summary"]["idle_held"] and r["summary"]["t_750rpm_s"] is not None
    note("passthrough", "none", 0, 0, None, True)


def test_single_drop_of_the_speed_frame_is_counted_and_nothing_else(runs):
    r = runs("single-drop-speed")
    assert len(r["faults"]) == 1
    c = rx(r["ecu"], "INV_Status")
    assert c["counter_jump"] == 1 and rejected(r["ecu"]) == 1 and rejected(r["plant"]) == 0
    assert_no_safe_entry(r)
    assert r["summary"]["idle_held"]
    note("single drop INV_Status", "drop", 1, c["counter_jump"], None, True)


def test_burst_drop_beyond_the_timeout_safe_state_then_re_arm(runs):
    r = runs("burst-drop-speed")
    drops = [f for f in r["faults"] if f["kind"] == "drop"]
    assert len(drops) >= 15
    e = r["ecu"]
    assert e["node"]["safe_entries"] == 1 and e["node"]["safe_reason"] == "feedback-lost"
    assert rx(e, "INV_Status")["timeouts"] == 1
    # The cause names the message: the frames stopped (the last one received was good).
    c = e["node"]["safe_cause"]
    assert (c["message"], c["cause"], c["last_frame_rejected"]) == ("INV_Status", "timed-out", None), c
    last, t_safe = safe_reaction_s(r, drops[0]["t"])
    assert t_safe - last <= TIMEOUT_S + CYCLE_S + 1e-4, t_safe - last
    # No torque requested while the feedback is invalid: every request after the last status
    # and before the re-arm is zero.
    a = [(t, n, v) for t, i, n, v in r["log"] if i == IFACE_A]
    t0 = min(t for t, n, v in a)
    rearm = next(f["t"] for f in r["faults"] if f["kind"] == "inject")
    assert all(v["TorqueReq"] == 0 for t, n, v in a if n == "ECU_TorqueReq" and t_safe <= t < t0 + rearm)
    # Re-armed (FaultReset sent), then cranking again after StartEngine.
    assert e["states_s"]["rearming"] > 0
    start2 = t0 + [f["t"] for f in r["faults"] if f["kind"] == "inject"][1]
    assert any(v["OpMode"] == 2 and v["TorqueReq"] != 0 for t, n, v in a if n == "ECU_TorqueReq" and t > start2)
    # The only rejection: the first status after the gap (its counter skipped 20 values).
    assert rejected(e) <= 1 and rejected(r["plant"]) == 0
    note("burst drop INV_Status (20 ms)", "drop", len(drops), "timeout", round(1e3 * (t_safe - last), 2), True)


def test_delay_beyond_the_timeout_safe_state(runs):
    r = runs("delay-speed")
    e = r["ecu"]
    assert e["node"]["safe_entries"] >= 1 and e["node"]["safe_reason"] == "feedback-lost"
    assert rx(e, "INV_Status")["timeouts"] >= 1
    last, t_safe = safe_reaction_s(r, r["faults"][0]["t"])
    assert t_safe - last <= TIMEOUT_S + CYCLE_S + 1e-4
    note("delay INV_Status 8 ms", "delay", len(r["faults"]), "timeout", round(1e3 * (t_safe - last), 2), True)


def test_repeated_counter_rejected(runs):
    r = runs("repeated-counter")
    n = len(r["faults"])
    c = rx(r["ecu"], "INV_Status")
    # n frames with one counter: n-1 repeats, then the next good frame jumps back into sequence.
    assert (c["counter_repeat"], c["counter_jump"]) == (n - 1, 1)
    assert rejected(r["ecu"]) == n and rejected(r["plant"]) == 0
    assert_no_safe_entry(r)
    note("repeated counter INV_Status", "counter_freeze", n, c["counter_repeat"] + c["counter_jump"], None, True)


def test_counter_jump_rejected(runs):
    r = runs("counter-jump")
    c = rx(r["plant"], "ECU_TorqueReq")
    assert len(r["faults"]) == 1 and c["counter_jump"] == 2 and rejected(r["plant"]) == 2
    note("counter jump ECU_TorqueReq", "counter_jump", 1, c["counter_jump"], None, True)


def test_bad_crc_rejected(runs):
    r = runs("bad-crc")
    c = rx(r["plant"], "ECU_TorqueReq")
    assert len(r["faults"]) == 1 and c["crc_error"] == 1 and c["counter_jump"] == 1 and rejected(r["plant"]) == 2
    assert r["plant"]["node"]["stats"]["torque_inhibits"] == 0
    note("bad CRC ECU_TorqueReq", "bad_crc", 1, c["crc_error"], None, True)


def test_wrong_dlc_rejected(runs):
    r = runs("wrong-dlc")
    c = rx(r["plant"], "ECU_TorqueReq")
    assert len(r["faults"]) == 1 and c["wrong_dlc"] == 1 and c["counter_jump"] == 1 and rejected(r["plant"]) == 2
    note("wrong DLC ECU_TorqueReq", "dlc", 1, c["wrong_dlc"], None, True)


def test_out_of_range_speed_rejected(runs):
    r = runs("out-of-range-speed")
    c = rx(r["ecu"], "INV_Status")
    assert len(r["faults"]) == 1 and c["out_of_range"] == 1 and rejected(r["ecu"]) == 1
    assert_no_safe_entry(r)
    note("out-of-range BsgSpeed", "override", 1, c["out_of_range"], None, True)


def test_stuck_speed_caught_by_plausibility(runs):
    r = runs("stuck-speed")
    e = r["ecu"]["node"]
    assert e["safe_entries"] == 1 and e["safe_reason"] == "implausible" and e["first_implausible"] == "stuck"
    assert rejected(r["ecu"]) == 0, "E2E was valid: only plausibility could tell"
    t_fault = r["faults"][0]["t"]
    a = [(t, n, v) for t, i, n, v in r["log"] if i == IFACE_A]
    t0 = min(t for t, n, v in a)
    t_safe = next(t for t, n, v in a if n == "ECU_TorqueReq" and t > t0 + t_fault and v["OpMode"] == 0)
    note("stuck BsgSpeed", "stuck", len(r["faults"]), "plausibility", round(1e3 * (t_safe - t0 - t_fault), 2), True)


def test_spoofed_torque_request_with_bad_e2e_never_applied(runs):
    r = runs("spoof-bad-e2e")
    n = len(r["faults"])
    c = rx(r["plant"], "ECU_TorqueReq")
    assert n == 5 and c["crc_error"] == n and rejected(r["plant"]) == n
    assert_spoof_not_applied(r)
    note("spoof ECU_TorqueReq, bad CRC", "inject", n, c["crc_error"], None, True)


def test_spoofed_torque_request_with_wrong_counter_never_applied(runs):
    r = runs("spoof-wrong-counter")
    c = rx(r["plant"], "ECU_TorqueReq")
    # The spoof is rejected; the monitor resyncs to its counter, so the next genuine frame is
    # rejected as well; then the genuine sequence is accepted again. If the VM stalled the
    # requests past their timeout right there, the first frame after the timeout only resyncs
    # (documented in dbc/monitor.rs), so the second rejection becomes that timeout.
    assert len(r["faults"]) == 1 and c["counter_jump"] + c["timeouts"] == 2
    assert c["counter_jump"] >= 1 and rejected(r["plant"]) == c["counter_jump"]
    assert_spoof_not_applied(r)
    note("spoof ECU_TorqueReq, wrong counter", "inject", 1, c["counter_jump"], None, True)


def test_a_valid_e2e_spoof_is_a_second_sender_and_latches_the_inverter_fault(runs):
    """Without authentication: the spoofed requests are well-formed, E2E cannot reject them.
    The genuine request after the first spoof repeats its counter with another payload: the
    plant's monitor flags a second sender, and with second_sender = "fault" the inverter latches
    its fault (FaultBits bit 7) within two request frames of the first spoof (allowing for a
    reported stall)."""
    r = runs("spoof-valid-e2e", "--set", "bus.monitor.second_sender=fault")
    c = rx(r["plant"], "ECU_TorqueReq")
    assert c["intrusion_second_sender"] >= 1, c
    b = [(t, v) for t, i, n, v in r["log"] if i == IFACE_B and n == "INV_Status" and v]
    t0 = min(t for t, i, n, v in r["log"])
    t_spoof = t0 + r["faults"][0]["t"]
    t_fault = next(t for t, v in b if t >= t_spoof and int(v["FaultBits"]) & 0x80)
    reaction = t_fault - t_spoof
    missed = r["plant"]["timing"]["missed_deadlines"]
    # Two request frames (2 ms), the plant's I/O step that sees the second (1 ms), its status.
    assert reaction <= 0.0035 or missed > 0 or stall_gap_s(r) > TIMEOUT_S, (reaction, missed)
    # From the fault on: zero torque, the inverter in its fault state.
    after = [v for t, v in b if t > t_fault + 0.0015]
    assert after and all(abs(v["ActTorque"]) < 0.5 and v["InvState"] == 4 for v in after[:50])
    # The ECU sees its inverter in fault and goes to its safe state; if the VM stalled it past
    # its feedback timeout first (missed deadlines, a status gap), that loss is the reason.
    reason = r["ecu"]["node"]["safe_reason"]
    stalled = r["ecu"]["timing"]["missed_deadlines"] > 0 or stall_gap_s(r) > TIMEOUT_S
    assert reason == "inverter-fault" or (stalled and reason == "feedback-lost"), r["ecu"]["node"]
    note("spoof ECU_TorqueReq, valid E2E", "inject", len(r["faults"]), c["intrusion_second_sender"],
         round(1e3 * reaction, 2), True)


def test_with_authentication_a_valid_e2e_spoof_is_never_applied(runs):
    """The same 20 spoofs with authenticated requests: the attacker has no key, every spoof fails
    its MAC at the inverter, is counted, and never applied; the genuine loop goes on (no second
    sender either: a rejected spoof leaves the counter sequence alone)."""
    r = runs("spoof-valid-e2e", secoc=True)
    n = sum(1 for f in r["faults"] if f["kind"] == "inject")
    c = rx(r["plant"], "ECU_TorqueReq")
    # Its MAC fails; or its freshness (the attacker's guess) already fails the window or the order.
    assert n == 20 and c["auth_bad_mac"] + c["auth_stale"] == n and rejected(r["plant"]) == n, c
    assert c["intrusion_second_sender"] == 0
    assert_spoof_not_applied(r)
    assert r["summary"]["idle_held"]
    note("spoof ECU_TorqueReq, valid E2E, authenticated", "inject", n, c["auth_bad_mac"] + c["auth_stale"], None, True)


def test_with_authentication_a_replayed_request_is_never_applied(runs):
    """A genuine request recorded while cranking and sent again ten times while idling: every
    field is the ECU's own, E2E included. Its freshness is old: each one is refused (stale, or a
    MAC made with another freshness value), counted, and the inverter's torque stays the genuine
    idle request's."""
    r = runs("replay-torque", secoc=True)
    replays = [f for f in r["faults"] if f["kind"] == "replay"]
    c = rx(r["plant"], "ECU_TorqueReq")
    assert len(replays) == 10 and c["auth_bad_mac"] + c["auth_stale"] == 10, c
    assert rejected(r["plant"]) == 10
    captured = next(f for f in r["faults"] if f["kind"] == "replay_capture")
    b = [(t, v) for t, i, n, v in r["log"] if i == IFACE_B and n == "INV_Status" and v]
    t0 = min(t for t, i, n, v in r["log"])
    t1, t2 = t0 + replays[0]["t"], t0 + replays[-1]["t"] + 0.02
    replayed_torque = r["log"] and next(v["TorqueReq"] for t, i, n, v in r["log"]
                                        if i == IFACE_A and n == "ECU_TorqueReq" and v
                                        and abs(t - t0 - captured["t"]) < 0.002)
    window = [v["ActTorque"] for t, v in b if t1 <= t <= t2]
    assert window and all(abs(x) < 5 for x in window), (replayed_torque, window)
    assert abs(replayed_torque) > 3, ("the recorded request should be a cranking torque", replayed_torque)
    assert_no_safe_entry(r)
    note("replay ECU_TorqueReq, authenticated", "replay", 10, c["auth_bad_mac"] + c["auth_stale"], None, True)


def test_high_priority_flood_at_95_percent_times_out_both_sides_then_re_arm(runs):
    r = runs("flood-95")
    ends = [f for f in r["faults"] if f["kind"] == "flood" and f["phase"] == "end"]
    assert ends and ends[0]["load_measured"] >= 0.9, ends
    e, p = r["ecu"], r["plant"]
    # The ECU: inverter status lost, safe state within the bound after the last status it got.
    assert rx(e, "INV_Status")["timeouts"] >= 1
    assert e["node"]["safe_entries"] == 1 and e["node"]["safe_reason"] == "feedback-lost"
    t_flood = next(f["t"] for f in r["faults"] if f["kind"] == "flood")
    a = [(t, n, v) for t, i, n, v in r["log"] if i == IFACE_A]
    t0a = min(t for t, n, v in a)
    t_safe = next(t for t, n, v in a if n == "ECU_TorqueReq" and t > t0a + t_flood and v["OpMode"] == 0)
    last = max(t for t, n, v in a if n == "INV_Status" and t < t_safe)
    assert t_safe - last <= TIMEOUT_S + CYCLE_S + 1e-4, t_safe - last
    # The inverter: its requests timed out too; it latched the fault and applied no torque
    # from then until the re-arm.
    assert rx(p, "ECU_TorqueReq")["timeouts"] >= 1
    b = [(t, v) for t, i, n, v in r["log"] if i == IFACE_B and n == "INV_Status" and v]
    t0b = min(t for t, v in b)
    rearm = next(f["t"] for f in r["faults"] if f["kind"] == "inject")
    fault = [t for t, v in b if v["InvState"] == 4]
    assert fault, "the inverter must latch its fault"
    assert all(v["ActTorque"] == 0 for t, v in b if fault[0] + CYCLE_S < t < t0b + rearm)
    # Re-armed: the fault is cleared (the inverter leaves state 4 after the re-arm only).
    assert all(t >= t0b + rearm for t, v in b if t > fault[0] and v["InvState"] != 4)
    assert b[-1][1]["InvState"] != 4 and e["states_s"]["rearming"] > 0
    # Every frame lost was refused by a full transmit queue (logged); only counter jumps after
    # such gaps and timeouts are rejected, no CRC, DLC or range error.
    lost = [f for f in r["faults"] if f["kind"] == "queue_full"]
    assert lost and r["gateway"]["wire"]["refused"] == len(lost)
    for rep in (e, p):
        for m in rep["node"]["rx"]:
            c = m["counts"]
            assert c.get("crc_error", 0) == c.get("wrong_dlc", 0) == c.get("out_of_range", 0) == 0, m
    assert rejected(e) + rejected(p) <= len(lost)
    w = r["gateway"]["wire"]
    note("flood 95 % of 500 kbit/s, 50 ms", "flood", ends[0]["frames"], "timeout", round(1e3 * (t_safe - last), 2), True)
    print(f"\nflood: wire {w}")


def test_random_frames_are_counted_as_unknown_and_change_nothing(runs):
    r = runs("random-frames")
    to_a = [f for f in r["faults"] if f["kind"] == "random" and f["fault"] == 0]
    to_b = [f for f in r["faults"] if f["kind"] == "random" and f["fault"] == 1]
    assert len(to_a) >= 90 and len(to_b) >= 90 and all(f["message"] is None for f in to_a + to_b)
    assert r["ecu"]["node"]["unknown_ids"] == len(to_a)
    assert r["plant"]["node"]["unknown_ids"] == len(to_b)
    assert rejected(r["ecu"]) == 0 and rejected(r["plant"]) == 0
    assert r["ecu"]["node"]["safe_entries"] == 0 and r["summary"]["idle_held"]
    note("random frames (cangen-like)", "random", len(to_a) + len(to_b), r["ecu"]["node"]["unknown_ids"] + r["plant"]["node"]["unknown_ids"], None, True)


def test_ecu_killed_and_restarted_inverter_safe_until_re_enabled(runs):
    kill, restart = 0.05, 0.15
    r = runs("ecu-restart", "--kill-ecu-at", str(kill), "--restart-ecu-at", str(restart),
             "--set", "scenario.duration_s=1.5")
    b = [(t, v) for t, i, n, v in r["log"] if i == IFACE_B and n == "INV_Status" and v]
    a = [(t, n, v) for t, i, n, v in r["log"] if i == IFACE_A]
    t0 = min(t for t, n, v in a)
    rearm, start = (t0 + f["t"] for f in r["faults"] if f["kind"] == "inject")
    # Requests stop at the kill; the inverter latches its fault within the timeout + a cycle.
    reqs = [t for t, n, v in a if n == "ECU_TorqueReq"]
    gap = max(y - x for x, y in zip(reqs, reqs[1:]))
    t_last = next(x for x, y in zip(reqs, reqs[1:]) if y - x == gap)
    t_fault = next(t for t, v in b if t > t_last and v["InvState"] == 4)
    assert t_fault - t_last <= TIMEOUT_S + CYCLE_S + 2e-4, t_fault - t_last
    # From the fault until the re-enable: zero torque, and the inverter stays in its fault with
    # the new ECU running (it finds the fault and neither starts nor asks for torque).
    assert all(v["ActTorque"] == 0 and v["InvState"] == 4 for t, v in b if t_fault + CYCLE_S < t < rearm)
    new_reqs = [(t, v) for t, n, v in a if n == "ECU_TorqueReq" and t > t_last + gap / 2]
    assert new_reqs and new_reqs[0][0] < rearm, "the restarted ECU must be on the bus before the re-arm"
    assert all(v["TorqueReq"] == 0 for t, v in new_reqs if t < start)
    # Re-enabled by the re-arm sequence, then the engine starts again and idles.
    e = r["ecu"]
    assert e["states_s"]["rearming"] > 0
    # To the end: the restarted ECU ends with the plant (its start line carries the end), so
    # no status times out after the plant stopped.
    assert_no_safe_entry(r)
    assert any(v["TorqueReq"] != 0 for t, v in new_reqs if t > start)
    assert b[-1][1]["InvState"] != 4
    assert r["summary"]["idle_held"], "the engine runs at idle at the end"
    note("ECU killed, restarted", "kill+restart", 1, "inverter fault", round(1e3 * (t_fault - t_last), 2), True)


def test_replay_of_a_recorded_failure_reproduces_it(bsg_hil, root, runs):
    """The ECU alone, fed the frames the ECU saw in the burst-drop run (gap and re-arm included),
    behaves as it did in the bench: the same safe-state entry and the same torque requests."""
    orig = runs("burst-drop-speed")
    out = root / "target" / "can-tests" / "faults" / "replay"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    ecu = subprocess.Popen(
        [str(bsg_hil), "ecu", "--config", "config/engine-start.toml", "--iface", IFACE_A, "--out", str(out),
         "--start-from-stdin", "--set", "bus.ecu_phase_s=0.0005"],
        cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    rep = subprocess.Popen(
        [sys.executable, "-m", "bsghil_tools.replay", str(orig["out"] / "candump.log"), "--iface", IFACE_A,
         "--from-iface", IFACE_A, "--to", "ECU", "--start-from-stdin"],
        cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert read_line(ecu, 300).strip() == "READY"
    assert read_line(rep, 300).strip() == "READY", stop_and_read(rep)
    import time
    start_ns = time.monotonic_ns() + 200_000_000
    for p in (ecu, rep):
        p.stdin.write(f"{start_ns}\n")
        p.stdin.flush()
    assert wait(ecu, 300) == 0
    _, err = communicate(rep, 60)
    summary = json.loads(err.strip().splitlines()[-1])
    new = json.loads((out / "ecu-report.json").read_text())
    assert new["node"]["safe_entries"] == 1 and new["node"]["safe_reason"] == "feedback-lost"
    assert rx(new, "INV_Status")["timeouts"] == 1

    def trace(p):
        rows = [l.split(",") for l in p.read_text().splitlines()[1:]]
        return [(float(t), float(q), int(float(s))) for t, _, q, s, *_ in rows]

    # Pair the two traces by cycle time, not by row: a cycle the emulated VM missed drops a row.
    o_all, n_all = trace(orig["out"] / "ecu-trace.csv"), trace(out / "ecu-trace.csv")
    by_t = {round(t / CYCLE_S, 1): (t, q, st) for t, q, st in n_all}
    pairs = [(row, by_t[round(row[0] / CYCLE_S, 1)]) for row in o_all if round(row[0] / CYCLE_S, 1) in by_t]
    assert len(pairs) >= 0.98 * len(o_all), (len(pairs), len(o_all))
    o, n = [p[0] for p in pairs], [p[1] for p in pairs]
    k = len(pairs)
    same_state = sum(o[i][2] == n[i][2] for i in range(k)) / k
    safe = lambda tr: next(t for t, q, s in tr if s == 4)  # noqa: E731
    assert abs(safe(o) - safe(n)) <= 2 * CYCLE_S, (safe(o), safe(n))
    assert same_state >= 0.99, same_state
    # Up to the tester's StartEngine the replayed ECU computes the same requests cycle by cycle
    # (the run-up, the lost feedback, the safe state, the re-arm). The command itself is not on
    # the plant's cycle grid, so in the replay it may land one ECU cycle earlier or later; the
    # re-crank then starts a cycle apart and its I-P integral differs by that cycle: after the
    # command the requests must agree to 10 % RMS.
    t_cmd = [f["t"] for f in orig["faults"] if f["kind"] == "inject"][-1]
    pre = [i for i in range(k) if o[i][0] < t_cmd]
    same_pre = sum(abs(o[i][1] - n[i][1]) < 0.01 for i in pre) / len(pre)
    post = [i for i in range(k) if o[i][0] >= t_cmd]
    rms = lambda xs: (sum(x * x for x in xs) / len(xs)) ** 0.5  # noqa: E731
    rel_post = rms([o[i][1] - n[i][1] for i in post]) / rms([o[i][1] for i in post])
    assert same_pre >= 0.99 and rel_post <= 0.10, (same_pre, rel_post)
    note("replay of burst-drop log", "replay", summary["frames"], f"{100 * same_pre:.1f}% equal", None, True)
    print(f"\nreplay: {summary}, states equal {100 * same_state:.2f} %, requests equal {100 * same_pre:.2f} % "
          f"before the StartEngine, {100 * rel_post:.1f} % RMS apart after it")


def test_gateway_latency_and_throughput_against_a_direct_path(root):
    out = root / "target" / "can-tests" / "faults" / "gwbench.json"
    p = run([sys.executable, "-m", "bsghil_tools.gwbench", "--a", IFACE_A, "--b", IFACE_B,
             "--duration-s", "2", "--json", str(out)], cwd=root, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    print("\n" + p.stdout)
    res = json.loads(out.read_text())
    assert res["direct"]["lost"] == 0 and res["gateway"]["lost"] == 0, "nothing lost at the design rate"
    assert res["frames"] >= 2 * 2000
    assert res["throughput"][0]["gateway_lost"] == 0


# The shared scenarios, with the bench arguments the VM tests above run them with. ecu-restart
# is the VM's alone: it kills and restarts the ECU process, which an offline run cannot.
SHARED = [
    ("single-drop-speed", (), False, True), ("burst-drop-speed", (), False, True),
    ("delay-speed", (), False, False), ("repeated-counter", (), False, False),
    ("counter-jump", (), False, True), ("bad-crc", (), False, True), ("wrong-dlc", (), False, True),
    ("out-of-range-speed", (), False, True), ("stuck-speed", (), False, True),
    ("spoof-bad-e2e", (), False, True), ("spoof-wrong-counter", (), False, True),
    ("spoof-valid-e2e", ("--set", "bus.monitor.second_sender=fault"), False, False),
    ("spoof-valid-e2e", (), True, True), ("replay-torque", (), True, True),
    ("flood-95", (), False, False), ("random-frames", (), False, True),
]
# Rejections judged on a frame's content: the same whenever it arrives.
CONTENT = ("wrong_dlc", "crc_error", "out_of_range", "auth")
# Rejections of the frame sequence: where a frame falls between cycles can change their number
# when a fault acts on timing (a delay, a flood, a race with the genuine sender).
SEQUENCE = ("counter_repeat", "counter_jump", "timeouts", "intrusion_second_sender", "quarantined")


def reason_counts(rx):
    out = {}
    for m in rx:
        c = m["counts"]
        d = {k: c.get(k, 0) for k in CONTENT + SEQUENCE if k != "auth"}
        d["auth"] = c.get("auth_bad_mac", 0) + c.get("auth_stale", 0)
        out[m["message"]] = d
    return out


def test_offline_and_vm_agree_on_every_shared_scenario(runs, bsg_hil, root):
    """Each shared scenario file run offline (`bsg-hil sim --faults`, simulated time) and in the
    VM through the python-can gateway: per node and message, the same content rejections (DLC,
    CRC, range, authentication) and unknown IDs, exactly; the same sequence rejections
    (counter, timeout, intrusion) exactly where no fault acts on timing, else on the same
    messages; the same safe state and reason; and offline, every rejection accounted for. A
    stalled VM may add timeouts and the counter jumps after them: then sequence counts are only
    required offline."""
    rows = []
    for name, args, secoc, timing_free in SHARED:
        r = runs(name, *args, secoc=secoc)
        config = "config/engine-start-secoc.toml" if secoc else "config/engine-start.toml"
        out = root / "target" / "can-tests" / "offline" / (name + ("-secoc" if secoc else ""))
        p = run([str(bsg_hil), "sim", config, "--faults", f"tests/faults/{name}.toml",
                 "--out", str(out), *args], cwd=root, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        off = json.loads((out / "summary.json").read_text())["bus"]
        acc = json.loads((out / "faults-account.json").read_text())
        assert not acc["unexplained"] and not acc["missed"] and not acc["undetected"], (name, acc)
        stalled = r["ecu"]["timing"]["missed_deadlines"] + r["plant"]["timing"]["missed_deadlines"] > 0 \
            or stall_gap_s(r) > TIMEOUT_S
        for node, vm_rep in (("plant", r["plant"]), ("ecu", r["ecu"])):
            vm, of = reason_counts(vm_rep["node"]["rx"]), reason_counts(off[node]["rx"])
            assert vm_rep["node"]["unknown_ids"] == off[node]["unknown_ids"], (name, node)
            for msg in sorted(set(vm) | set(of)):
                v, o = vm.get(msg, {}), of.get(msg, {})
                for k in CONTENT:
                    assert v.get(k, 0) == o.get(k, 0), (name, node, msg, k, v, o)
                vs, os_ = sum(v.get(k, 0) for k in SEQUENCE), sum(o.get(k, 0) for k in SEQUENCE)
                if timing_free and not stalled:
                    for k in SEQUENCE:
                        assert v.get(k, 0) == o.get(k, 0), (name, node, msg, k, v, o)
                elif not stalled:
                    assert (vs > 0) == (os_ > 0), (name, node, msg, v, o)
        ve, oe = r["ecu"]["node"], off["ecu"]
        # A stall past the feedback timeout makes the VM's ECU enter its safe state for lost
        # feedback, before or instead of the scenario's reason.
        if not (stalled and ve["safe_reason"] == "feedback-lost"):
            assert (ve["safe_entries"] > 0) == (oe["safe_entries"] > 0), (name, ve, oe)
            assert ve["safe_reason"] == oe["safe_reason"], (name, ve, oe)
        rows.append((name + (" (secoc)" if secoc else ""), sum(m["rejected"] for m in off["plant"]["rx"] + off["ecu"]["rx"]),
                     rejected(r["plant"]) + rejected(r["ecu"]), oe["safe_reason"], "stalled" if stalled else ""))
    print("\n{:<28} {:>9} {:>9} {:>16} {}".format("scenario", "offline", "vm", "safe reason", ""))
    for row in rows:
        print("{:<28} {:>9} {:>9} {:>16} {}".format(*(str(x) for x in row)))


def test_zz_print_the_campaign_table(capsys):
    with capsys.disabled():
        print("\n{:<36} {:<15} {:>8} {:>13} {:>14} {:>5}".format("scenario", "fault", "injected", "detected", "reaction ms", "pass"))
        for row in RESULTS:
            print("{:<36} {:<15} {:>8} {:>13} {:>14} {:>5}".format(*(str(x) if x is not None else "-" for x in row)))
    assert RESULTS
