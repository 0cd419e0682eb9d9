"""`bsg-hil monitor --tui` driven in tmux (send-keys, capture-pane) against a replayed candump log:
an offline run with a fault (`sim --bus-log --faults tests/faults/burst-drop-speed.toml`: 20 ms
without inverter status, the ECU's safe state, a re-arm, a restart). The screen shows every
message with its rate within 5 % of the DBC's cycle, the timeout and the ECU's safe state as
events; the keys filter, pause and quit; the counts it prints on quit equal the log's lines per
ID (counted here) and the receiving nodes' own reports."""

import collections
import json
import re
import shutil
import subprocess
import time
import uuid

import pytest
from conftest import communicate, host_now, read_line, run, stop_and_read, wait

DBC_HZ = {"ECU_TorqueReq": 1000, "ECU_EngineCmd": 100, "INV_Status": 1000, "ENG_Status": 100,
          "VEH_Status": 50, "DRV_Input": 50, "INV_Power": 100}


def tmux(*args, check=True):
    return subprocess.run(["tmux", *args], capture_output=True, text=True, check=check)


def screen(name):
    return tmux("capture-pane", "-t", name, "-p").stdout


def wait_for(name, text, timeout=30.0, absent=None):
    """The screen once it shows `text` (and, with `absent`, no longer shows that). With `absent`
    the condition must hold on two captures in a row: a capture taken while the terminal is
    being redrawn (seen on a loaded host: "Enter aply") can lack a text that is still there."""
    end = host_now() + timeout
    held = 0
    while host_now() < end:
        s = screen(name)
        if text in s and (absent is None or absent not in s):
            held += 1
            if absent is None or held >= 2:
                return s
        else:
            held = 0
        time.sleep(0.2)
    raise AssertionError(f"{text!r} never shown (without {absent!r}); the screen:\n{screen(name)}")


@pytest.fixture
def session():
    if shutil.which("tmux") is None:
        pytest.fail("tmux is not installed (tools/test installs it)")
    name = "bsgmon-" + uuid.uuid4().hex[:8]
    yield name
    tmux("kill-session", "-t", name, check=False)


def test_the_tui_on_a_replayed_log(bsg_hil, root, tmp_path, session):
    run_dir = tmp_path / "run"
    subprocess.run([str(bsg_hil), "sim", "config/engine-start.toml", "--set", "scenario.duration_s=3", "--bus-log",
                    "--faults", "tests/faults/burst-drop-speed.toml", "--out", str(run_dir)],
                   cwd=root, check=True, capture_output=True)
    log = run_dir / "candump.log"
    by_id = collections.Counter(line.split()[2].split("#")[0] for line in log.read_text().splitlines())
    out = tmp_path / "final.json"
    cmd = (f"cd {root} && {bsg_hil} monitor --tui --config config/engine-start.toml --log {log} --speed 2"
           f" > {out}; echo EXIT $? >> {out}; sleep 60")
    tmux("new-session", "-d", "-s", session, "-x", "160", "-y", "50", cmd)
    s = wait_for(session, "(log ended)")
    # Every message, at its DBC rate (the rate over the last second of the log).
    for name, hz in DBC_HZ.items():
        m = re.search(rf"^│\S+\s+{name}\s+([0-9.]+)\s+([0-9.]+)", s, re.M)
        assert m, f"{name} not on the screen:\n{s}"
        rate, dbc = float(m.group(1)), float(m.group(2))
        assert dbc == hz and abs(rate / hz - 1) < 0.05, (name, rate, hz)
    # The injected fault and the reaction to it, as events.
    assert "timeout: INV_Status" in s, s
    assert "inverter_mode: torque -> off (ECU safe state or shutdown)" in s, s
    assert "engine_state: cranking -> running" in s
    # Keys: a filter, pause, then quit.
    tmux("send-keys", "-t", session, "/", "I", "N", "V", "Enter")
    # Applied: the title shows it, the editing line ("filter: INV_ (Enter apply...") is gone.
    s = wait_for(session, "filter: INV", absent="Esc clear")
    assert "INV_Status" in s and "ECU_TorqueReq" not in s
    tmux("send-keys", "-t", session, "p")
    wait_for(session, "[PAUSED]")
    tmux("send-keys", "-t", session, "q")
    end = host_now() + 10
    while "EXIT" not in (out.read_text() if out.exists() else "") and host_now() < end:
        time.sleep(0.1)
    text = out.read_text()
    assert text.strip().endswith("EXIT 0"), text[-500:]
    final = json.loads([l for l in text.splitlines() if l.startswith("{")][-1])
    assert final["final"] is True and final["frames_sent"] == 0
    # Its rates: the means since the first frame (3 s of log).
    for m in final["messages"]:
        if m["message"] in DBC_HZ:
            assert abs(m["rate_hz"] / DBC_HZ[m["message"]] - 1) < 0.05, m
    got = {m["message"]: m["received"] for m in final["messages"]}
    ids = {m["message"]: "%03X" % m["id"] for m in final["messages"]}
    for name, n in got.items():
        assert n == by_id[ids[name]], (name, n, by_id[ids[name]])
    # ... and equal the receiving nodes' reports of the same run.
    bus = json.loads((run_dir / "summary.json").read_text())["bus"]
    for side in ("ecu", "plant"):
        for rx in bus[side]["rx"]:
            assert got[rx["message"]] == rx["counts"]["received"], (side, rx["message"])
            assert [m for m in final["messages"] if m["message"] == rx["message"]][0]["timeouts"] == rx["counts"]["timeouts"]


def test_a_bad_log_is_refused_naming_the_line(bsg_hil, root, tmp_path):
    for bad in ("(nan) vcan0 110#00\n", "(inf) vcan0 110#00\n", "(1e30) vcan0 110#00\n"):
        log = tmp_path / "bad.log"
        log.write_text(bad)
        p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log", str(log)],
                           cwd=root, capture_output=True, text=True)
        assert p.returncode == 2 and "bad.log:1" in p.stderr and "finite time" in p.stderr, (bad, p.stderr)
    p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log", str(log),
                        "--speed", "1e-300"], cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "--speed" in p.stderr, p.stderr
    log = tmp_path / "bad.log"
    log.write_text("(0.000) vcan0 110#00\n(0.001) vcan0 11G#00\n")
    p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log", str(log)],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "bad.log:2" in p.stderr, p.stderr
    log.write_text("110#00\n")
    p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log", str(log)],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "without a finite time" in p.stderr, p.stderr


def test_the_json_monitor_reads_a_log_too(bsg_hil, root, tmp_path):
    """Without --tui: the same monitor over the log as fast as it reads, a JSON line per period and
    the final one."""
    run_dir = tmp_path / "run"
    subprocess.run([str(bsg_hil), "sim", "config/engine-start.toml", "--bus-log", "--out", str(run_dir)],
                   cwd=root, check=True, capture_output=True)
    p = run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log",
             str(run_dir / "candump.log"), "--speed", "0", "--period-s", "0.25", "--quiet"],
            cwd=root, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(l) for l in p.stdout.splitlines()]
    assert lines[-1]["final"] and len(lines) >= 4
    # One report per period of bus time, rates over the time each covers.
    ts = [l["t_s"] for l in lines[:-1]]
    assert all(b - a > 0.1 for a, b in zip(ts, ts[1:])), ts
    for l in lines[1:]:
        inv = [m for m in l["messages"] if m["message"] == "INV_Status"][0]
        assert abs(inv["rate_hz"] / 1000 - 1) < 0.05, (l["t_s"], inv["rate_hz"])
    # A message seen in the report before reads its DBC rate exactly: the frames since then over
    # the time between their arrivals (the log's times are whole microseconds: 1e-5 of 0.25 s).
    # Frames counted over a report's 0.25 s would read a 50 Hz message as 48 or 52 Hz.
    for prev, l in zip(lines[:-2], lines[1:-1]):
        seen = {m["message"] for m in prev["messages"]}
        for m in l["messages"]:
            if m["message"] in DBC_HZ and m["message"] in seen:
                assert abs(m["rate_hz"] / DBC_HZ[m["message"]] - 1) < 1e-4, (l["t_s"], m)
    # The first line's: from each message's first frame, the frames after it over their span
    # (all its frames over the time since the first read 100 Hz as 102 Hz in a short log).
    for m in lines[0]["messages"]:
        if m["message"] in DBC_HZ and m["received"] >= 2:
            assert abs(m["rate_hz"] / DBC_HZ[m["message"]] - 1) < 1e-4, m
    inv = [m for m in lines[-1]["messages"] if m["message"] == "INV_Status"][0]
    assert inv["received"] == sum(1 for l in (run_dir / "candump.log").read_text().splitlines() if " 110#" in l)
    assert inv["timeouts"] == 0 and inv["rejected"] == 0


def test_the_monitor_counts_what_the_receiving_nodes_count_at_a_timeouts_edge(bsg_hil, root, tmp_path):
    """A counter jump on the vendor's 10 ms status: two rejected frames, the next good one 30 ms
    after the last, exactly its timeout. The nodes drain every frame of an instant before they
    poll; the monitor on the log does the same, so its counts of every message equal those of
    the node that receives it (it counted a second timeout, polling after another message's
    frame of that instant)."""
    faults = tmp_path / "f.toml"
    faults.write_text('[[fault]]\nkind = "counter_jump"\nmessage = "MCU_Status1"\ndirection = "b_to_a"\n'
                      'at_s = 0.3\njump = 3\n')
    run_dir = tmp_path / "run"
    subprocess.run([str(bsg_hil), "sim", "config/vendor-inverter.toml", "--bus-log", "--faults", str(faults),
                    "--out", str(run_dir)], cwd=root, check=True, capture_output=True)
    p = run([str(bsg_hil), "monitor", "--config", "config/vendor-inverter.toml", "--log",
             str(run_dir / "candump.log"), "--speed", "0", "--quiet"],
            cwd=root, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    mon = {m["message"]: m for m in json.loads(p.stdout.splitlines()[-1])["messages"]}
    bus = json.loads((run_dir / "summary.json").read_text())["bus"]
    # The log is what the gateway handed on: the ECU's view of the plant's frames, and the
    # plant's of the ECU's.
    nodes = {m["message"]: m["counts"] for side in ("ecu", "plant") for m in bus[side]["rx"] if m["counts"]["received"]}
    # Two frames rejected: the next good one comes exactly a timeout after the last, not later.
    assert nodes["MCU_Status1"]["timeouts"] == 0 and nodes["MCU_Status1"]["counter_jump"] == 2, nodes["MCU_Status1"]
    for name, c in nodes.items():
        m = mon[name]
        assert (m["received"], m["timeouts"]) == (c["received"], c["timeouts"]), (name, m, c)


@pytest.mark.vcan
@pytest.mark.skipif(not __import__("os").environ.get("BSG_HIL_VCAN") or not __import__("os").path.exists("/sys/class/net/vcan1"),
                    reason="needs vcan0 and vcan1: run tools/vcan-vm tools/test-can")
def test_the_tui_on_the_running_bench(bsg_hil, root, tmp_path, session):
    """The bench in the VM (ECU on vcan0, plant on vcan1, the python-can gateway between them
    applying burst-drop-speed: 20 ms without inverter status), the monitor's TUI on vcan0: the
    messages at their rates while the bench runs, the timeout, the ECU's safe state and its re-arm
    (off -> fault-reset -> standby) as events; on quit its counts equal the bench recorder's of vcan0 exactly, and the ECU's report of
what it received but for the frames after its loop ended (at most 2)."""
    import os
    import signal
    import sys
    iface = os.environ["BSG_HIL_VCAN"]
    out = tmp_path / "bench"
    out.mkdir()
    final = tmp_path / "final.json"
    cmd = (f"cd {root} && {bsg_hil} monitor --tui --config config/engine-start.toml --iface {iface}"
           f" > {final}; echo EXIT $? >> {final}; sleep 120")
    tmux("new-session", "-d", "-s", session, "-x", "160", "-y", "80", cmd)
    wait_for(session, "bsg-hil monitor")
    gw = subprocess.Popen(
        [sys.executable, "-m", "bsghil_tools.gateway", "--a", iface, "--b", "vcan1", "--dbc", "dbc/bsg_p0.dbc",
         "--scenario", "tests/faults/burst-drop-speed.toml", "--log", str(out / "faults.jsonl"),
         "--duration-s", "3600", "--summary", str(out / "gateway.json")],
        cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert read_line(gw, 300).strip() == "READY", stop_and_read(gw)
    bench = subprocess.Popen(
        [str(bsg_hil), "bench", "config/engine-start.toml", "--iface", iface, "--plant-iface", "vcan1",
         "--out", str(out), "--set", "bus.ecu_phase_s=0.0005", "--set", "scenario.duration_s=4"],
        cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(session, "engine_state: cranking -> running", timeout=60)
        time.sleep(1.5)  # a full second of rate window inside the run
        s = screen(session)
    finally:
        b_out, b_err = communicate(bench, 600)
        gw.send_signal(signal.SIGINT)
        wait(gw, 30)
    assert bench.returncode == 0, b_out + b_err
    for name, hz in DBC_HZ.items():
        m = re.search(rf"^│\S+\s+{name}\s+([0-9.]+)\s+([0-9.]+)", s, re.M)
        assert m, f"{name} not on the screen:\n{s}"
        assert abs(float(m.group(1)) / hz - 1) < 0.05, (name, m.group(1), hz, s)
    # The events while it ran (the bench's end times every message out later).
    assert "timeout: INV_Status" in s, s
    # The safe state, then the tester's re-arm: the ECU's one-cycle fault-reset is seen too.
    assert "inverter_mode: torque -> off (ECU safe state or shutdown)" in s, s
    assert "inverter_mode: off -> fault-reset" in s and "inverter_mode: fault-reset -> standby" in s, s
    tmux("send-keys", "-t", session, "q")
    end = host_now() + 10
    while "EXIT" not in (final.read_text() if final.exists() else "") and host_now() < end:
        time.sleep(0.1)
    text = final.read_text()
    assert text.strip().endswith("EXIT 0"), text[-500:]
    got = {m["message"]: m for m in json.loads([l for l in text.splitlines() if l.startswith("{")][-1])["messages"]}
    # The bench's own recorder of vcan0 saw the same frames, exactly; the ECU the same but for the
    # frames that came after its loop had ended (the plant's last cycle or two).
    recorded = collections.Counter(l.split()[2].split("#")[0] for l in (out / "candump.log").read_text().splitlines()
                                   if l.split()[1] == iface)
    for name, m in got.items():
        assert m["received"] == recorded["%03X" % m["id"]], (name, m["received"], recorded["%03X" % m["id"]])
    ecu = json.loads((out / "ecu-report.json").read_text())
    # The ECU's loop ran to the scenario's end (its last cycle within one of 4 s).
    assert abs(ecu["last_t_s"] - 4.0) <= 0.0015, ecu["last_t_s"]
    # The ECU drains the bus at the start of each cycle and sends after: what the recorder saw on
    # vcan0 after the ECU's last frame, the ECU never read (the plant's frames come through the
    # gateway, some milliseconds late in the VM), and one per message can fall between the last
    # drain and the last send.
    lines = [l.split() for l in (out / "candump.log").read_text().splitlines()]
    ids = [l[2].split("#")[0] for l in lines if l[1] == iface]
    ecu_ids = {"%03X" % got[m["message"]]["id"] for m in ecu["node"]["tx"] if m["message"] in got}
    assert ecu_ids, ecu["node"]["tx"]
    last_ecu = max(i for i, x in enumerate(ids) if x in ecu_ids)
    after = collections.Counter(ids[last_ecu + 1:])
    for rx in ecu["node"]["rx"]:
        extra = got[rx["message"]]["received"] - rx["counts"]["received"]
        bound = after["%03X" % got[rx["message"]]["id"]] + 1
        assert 0 <= extra <= bound, (rx["message"], got[rx["message"]]["received"],
                                     rx["counts"]["received"], bound)
        if rx["message"] == "INV_Status":
            assert rx["counts"]["timeouts"] >= 1 and got["INV_Status"]["timeouts"] >= 1
