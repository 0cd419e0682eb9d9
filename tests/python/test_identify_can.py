"""Identifying the belt over CAN (`bsg-hil identify --from-run`): the bench with the identify
scenario on a real SocketCAN (in the VM), the ECU process's own record analysed, against the
same identification offline. Marked `vcan`."""

import json
import os
import shutil
import subprocess

import pytest
from conftest import run

IFACE = os.environ.get("BSG_HIL_VCAN", "")
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not IFACE or not os.path.exists(f"/sys/class/net/{IFACE}"),
                       reason="needs a CAN interface: run tools/vcan-vm tools/test-can"),
]


def test_identification_over_can_agrees_with_the_offline_one(bsg_hil, root):
    out = root / "target" / "can-tests" / "identify"
    shutil.rmtree(out, ignore_errors=True)
    bench = run([str(bsg_hil), "bench", "config/identify.toml", "--iface", IFACE, "--out", str(out / "run")],
                cwd=root, capture_output=True, text=True, timeout=900)
    assert bench.returncode == 0, bench.stdout + bench.stderr
    ecu = json.loads((out / "run" / "ecu-report.json").read_text())
    if ecu["node"]["safe_entries"] > 0 and ecu["timing"]["missed_deadlines"] > 0:
        pytest.skip(f"the VM stalled ({ecu['timing']['missed_deadlines']} missed deadlines) and the ECU lost its "
                    "feedback: no idle to identify at (a stall, not the identification)")
    p = run([str(bsg_hil), "identify", "config/identify.toml", "--from-run", str(out / "run"),
             "--out", str(out / "can")], cwd=root, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    q = run([str(bsg_hil), "identify", "config/identify.toml", "--out", str(out / "offline")],
            cwd=root, capture_output=True, text=True, timeout=300)
    assert q.returncode == 0, q.stdout + q.stderr
    can_id = json.loads((out / "can" / "identify.json").read_text())
    off = json.loads((out / "offline" / "identify.json").read_text())
    print("\nover CAN: " + p.stdout.splitlines()[0] + "\noffline:  " + q.stdout.splitlines()[0])
    for key in ("omega0_rad_s", "omega02_rad_s"):
        assert abs(can_id[key] / off[key] - 1) < 0.03, (key, can_id[key], off[key])
    # The loop over CAN is the bench's: its delay is in the fit, not in the belt.
    assert can_id["loop_delay_s"] > 0 and can_id["coherence_mean"] > 0.6
