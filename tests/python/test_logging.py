"""The processes' log (marked `bus`): with RUST_LOG=debug and --log-format json every stderr line
of the bench and its processes is one JSON object, and the state changes of both nodes are
there as events; at the default level (info) they are not."""

import json
import os
import shutil
import subprocess

import pytest
from conftest import run

pytestmark = pytest.mark.bus


def run_bench(bsg_hil, root, bus, out, env):
    out = root / "target" / "bus-tests" / out
    shutil.rmtree(out, ignore_errors=True)
    p = run([str(bsg_hil), "bench", "config/engine-start.toml", "--iface", bus, "--out", str(out),
             "--log-format", "json"], cwd=root, capture_output=True, text=True, timeout=600,
            env={**os.environ, **env})
    assert p.returncode == 0, p.stdout + p.stderr
    return [json.loads(l) for l in p.stderr.splitlines()]


def test_state_changes_are_tracing_events_one_json_object_per_line(bsg_hil, root, bus):
    events = run_bench(bsg_hil, root, bus, "log-debug", {"RUST_LOG": "debug"})
    changes = {(e["node"], e["from"], e["to"]) for e in events if e.get("message") == "state change"}
    assert ("ecu", "standby", "cranking") in changes, changes
    assert any(n == "plant" and t == "torque-control" for n, _, t in changes), changes
    ends = [e for e in events if e.get("message") == "process ended"]
    assert {e["process"] for e in ends} == {"plant", "ecu"}
    assert all("timestamp" in e and "level" in e for e in events)
    quiet = run_bench(bsg_hil, root, bus, "log-info", {"RUST_LOG": "info"})
    assert not [e for e in quiet if e["level"] == "DEBUG"]
    assert any(e.get("message") == "process ended" for e in quiet)
