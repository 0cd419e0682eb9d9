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

DBC_HZ = {"ECU_TorqueReq": 1000, "ECU_EngineCmd": 100, "INV_Status": 1000, "ENG_Status": 100,
          "VEH_Status": 50, "DRV_Input": 50, "INV_Power": 100}


def tmux(*args, check=True):
    return subprocess.run(["tmux", *args], capture_output=True, text=True, check=check)


def screen(name):
    return tmux("capture-pane", "-t", name, "-p").stdout


def wait_for(name, text, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = screen(name)
        if text in s:
            return s
        time.sleep(0.2)
    raise AssertionError(f"{text!r} never shown; the screen:\n{screen(name)}")


@pytest.fixture
def session():
    if shutil.which("tmux") is None:
        pytest.fail("tmux is not installed (tools/test installs it)")
    name = "bsgmon-" + uuid.uuid4().hex[:8]
    yield name
    tmux("kill-session", "-t", name, check=False)


def test_the_tui_on_a_replayed_log(bsg_hil, root, tmp_path, session):
    run = tmp_path / "run"
    subprocess.run([str(bsg_hil), "sim", "config/engine-start.toml", "--set", "scenario.duration_s=3", "--bus-log",
                    "--faults", "tests/faults/burst-drop-speed.toml", "--out", str(run)],
                   cwd=root, check=True, capture_output=True)
    log = run / "candump.log"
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
    s = wait_for(session, "filter: INV")
    assert "INV_Status" in s and "ECU_TorqueReq" not in s
    tmux("send-keys", "-t", session, "p")
    wait_for(session, "[PAUSED]")
    tmux("send-keys", "-t", session, "q")
    end = time.monotonic() + 10
    while "EXIT" not in (out.read_text() if out.exists() else "") and time.monotonic() < end:
        time.sleep(0.1)
    text = out.read_text()
    assert text.strip().endswith("EXIT 0"), text[-500:]
    final = json.loads([l for l in text.splitlines() if l.startswith("{")][-1])
    assert final["final"] is True and final["frames_sent"] == 0
    got = {m["message"]: m["received"] for m in final["messages"]}
    ids = {m["message"]: "%03X" % m["id"] for m in final["messages"]}
    for name, n in got.items():
        assert n == by_id[ids[name]], (name, n, by_id[ids[name]])
    # ... and equal the receiving nodes' reports of the same run.
    bus = json.loads((run / "summary.json").read_text())["bus"]
    for side in ("ecu", "plant"):
        for rx in bus[side]["rx"]:
            assert got[rx["message"]] == rx["counts"]["received"], (side, rx["message"])
            assert [m for m in final["messages"] if m["message"] == rx["message"]][0]["timeouts"] == rx["counts"]["timeouts"]


def test_a_bad_log_is_refused_naming_the_line(bsg_hil, root, tmp_path):
    log = tmp_path / "bad.log"
    log.write_text("(0.000) vcan0 110#00\n(0.001) vcan0 11G#00\n")
    p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log", str(log)],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "bad.log:2" in p.stderr, p.stderr
    log.write_text("110#00\n")
    p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log", str(log)],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "without a time" in p.stderr, p.stderr


def test_the_json_monitor_reads_a_log_too(bsg_hil, root, tmp_path):
    """Without --tui: the same monitor over the log as fast as it reads, a JSON line per period and
    the final one."""
    run = tmp_path / "run"
    subprocess.run([str(bsg_hil), "sim", "config/engine-start.toml", "--bus-log", "--out", str(run)],
                   cwd=root, check=True, capture_output=True)
    p = subprocess.run([str(bsg_hil), "monitor", "--config", "config/engine-start.toml", "--log",
                        str(run / "candump.log"), "--speed", "0", "--period-s", "0.2", "--quiet"],
                       cwd=root, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(l) for l in p.stdout.splitlines()]
    assert lines[-1]["final"] and len(lines) >= 4
    inv = [m for m in lines[-1]["messages"] if m["message"] == "INV_Status"][0]
    assert inv["received"] == sum(1 for l in (run / "candump.log").read_text().splitlines() if " 110#" in l)
    assert inv["timeouts"] == 0 and inv["rejected"] == 0
