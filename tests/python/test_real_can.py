"""A vendor's inverter over real CAN controllers (marked `vcan`: in tools/vcan-vm, which gives
three SJA1000 controllers on one emulated bus as can0, can1 and can2 — BSG_HIL_CAN — with the
kernel's kvaser_pci/sja1000 drivers, 500 kbit/s, restart-ms 100, can2 listen-only).

The ECU on can0 drives the ACME MCU of config/vendor-inverter.toml, which the plant plays on
can1; `bsg-hil monitor` listens on can2. Everything is judged from the recorded bus with
cantools against the vendor's DBC and by the vendor's own checksum rule written here, not by
the Rust code.
"""

import json
import os
import shutil
import signal
import statistics
import subprocess
import time

import cantools
import pytest
from conftest import communicate, run

CAN = os.environ.get("BSG_HIL_CAN", "").split()
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(len(CAN) < 3, reason="needs three CAN controllers on one bus: run in tools/vcan-vm"),
]
CFG = "config/vendor-inverter.toml"
VENDOR = "dbc/examples/acme_bsg48_mcu.dbc"
DISARM_CYCLES = 5  # [envelope] disarm_cycles in config/vendor-inverter.toml
CYCLE_S = 0.010


def vendor_checksum_ok(data: bytes) -> bool:
    """The MCU manual's rule: byte 7 = 0xFF XOR bytes 0..6."""
    x = 0xFF
    for b in data[:7]:
        x ^= b
    return x == data[7]


def bench(bsg_hil, root, name, *extra):
    out = root / "target" / "can-tests" / name
    shutil.rmtree(out, ignore_errors=True)
    p = run([str(bsg_hil), "bench", CFG, "--iface", "can0", "--plant-iface", "can1", "--record", "can0",
             "--out", str(out), *extra], cwd=root, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    return out


def read_log(root, out):
    vendor = cantools.database.load_file(root / VENDOR)
    bench_db = cantools.database.load_file(root / "dbc/bsg_p0.dbc")
    rows = []
    for line in (out / "candump.log").read_text().splitlines():
        ts, _, frame = line.split()
        ident, data = frame.split("#")
        fid, data = int(ident, 16), bytes.fromhex(data)
        ext = len(ident) == 8
        db = vendor if ext else bench_db
        msg = db.get_message_by_frame_id(fid)  # every frame is one of the two DBCs' messages
        rows.append((float(ts[1:-1]), msg.name, ext, data, msg.decode(data, decode_choices=False)))
    return rows


def test_the_vendor_inverter_over_can0_can1_with_the_monitor_listening(bsg_hil, root):
    mon = subprocess.Popen([str(bsg_hil), "monitor", "--config", CFG, "--iface", "can2", "--quiet"], cwd=root,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2)
    try:
        # Arming takes its 20 precondition cycles (0.2 s at 10 ms) before the start sequence
        # begins: a longer run, so that the engine has idled a while after the release.
        out = bench(bsg_hil, root, "vendor", "--arm", "--confirm", "can0", "--set", "scenario.duration_s=1.5")
    finally:
        time.sleep(0.5)
        mon.send_signal(signal.SIGINT)
        mon_out, mon_err = communicate(mon, 120)
    s = json.loads((out / "summary.json").read_text())
    ecu = json.loads((out / "ecu-report.json").read_text())
    plant = json.loads((out / "plant-report.json").read_text())
    # The start reaches 750 rpm and idles; the report shows the tuning for the 10 ms loop.
    assert s["t_750rpm_s"] is not None and s["idle_held"], s
    t = ecu["tuning"]
    assert t["cycle_s"] == CYCLE_S and t["stability_margin"] >= 0.01 and t["gain_factor"] < 1.0, t
    assert ecu["node"]["arming"]["armed_at_s"] is not None and ecu["node"]["arming"]["mode"] == "confirmed"
    rows = read_log(root, out)
    vendor_rows = [r for r in rows if r[2]]
    assert len(vendor_rows) > 150
    # Every vendor frame: its checksum by the vendor's rule, its counter in sequence, its cycle.
    by_msg = {}
    for t_s, name, _, data, v in vendor_rows:
        assert vendor_checksum_ok(data), (name, data.hex())
        by_msg.setdefault(name, []).append((t_s, v["MCU_AliveCnt"]))
    for name, seq in by_msg.items():
        assert all((b[1] - a[1]) % 16 == 1 for a, b in zip(seq, seq[1:])), name
        gaps = [b[0] - a[0] for a, b in zip(seq, seq[1:])]
        want = cantools.database.load_file(root / VENDOR).get_message_by_name(name).cycle_time / 1000
        assert abs(statistics.median(gaps) - want) <= 0.05 * want, (name, statistics.median(gaps))
    assert set(by_msg) == {"MCU_Command", "MCU_Status1", "MCU_Status2"}
    # The monitor: never sent (every logged frame is a process's), counts equal the reports.
    final = [json.loads(l) for l in mon_out.splitlines()][-1]
    assert final["final"] and final["listen_only"] is True and final["send_attempts_refused"] == 0, mon_err
    sent = {}
    for rep in (plant, ecu):
        for m in rep["node"]["tx"]:
            sent[m["message"]] = m["sent"]
    logged = {}
    for r in rows:
        logged[r[1]] = logged.get(r[1], 0) + 1
    assert logged == sent, (logged, sent)
    seen = {m["message"]: m["received"] for m in final["messages"]}
    assert seen == sent, (seen, sent)
    rejected_by_processes = sum(m["rejected"] for rep in (plant, ecu) for m in rep["node"]["rx"])
    assert sum(m["rejected"] for m in final["messages"]) == rejected_by_processes == 0


def test_unarmed_on_can0_the_ecu_sends_nothing_that_enables_or_requests_torque(bsg_hil, root):
    out = bench(bsg_hil, root, "vendor-unarmed")
    rows = read_log(root, out)
    cmds = [v for _, name, _, _, v in rows if name == "MCU_Command"]
    assert len(cmds) > 70
    assert all(v["MCU_TrqCmd"] == 0 and v["MCU_ModeReq"] == 0 for v in cmds), "torque or a mode other than Off"
    assert max(v["CrankSpeed"] for _, name, _, _, v in rows if name == "ENG_Status") < 50
    ecu = json.loads((out / "ecu-report.json").read_text())
    assert ecu["node"]["arming"]["mode"] == "unconfirmed" and ecu["node"]["arming"]["armed_at_s"] is None


def test_ctrl_c_disarms_within_the_disarm_cycles(bsg_hil, root):
    out = bench(bsg_hil, root, "vendor-sigint", "--arm", "--confirm", "can0", "--interrupt-ecu-at", "0.3")
    ecu = json.loads((out / "ecu-report.json").read_text())
    assert ecu["exit"] == "signal" and ecu["deactivation_cycles"] == DISARM_CYCLES
    cmds = [(t, v) for t, name, _, _, v in read_log(root, out) if name == "MCU_Command"]
    live = [i for i, (t, v) in enumerate(cmds) if v["MCU_ModeReq"] == 5]  # TorqueCtrl
    assert live, "the ECU was commanding torque"
    tail = cmds[live[-1] + 1:]
    # After the last torque-mode frame: exactly the disarm sequence (torque 0, mode Off), one per
    # cycle, the first within one cycle, then nothing more from the ECU.
    assert len(tail) == DISARM_CYCLES, tail
    assert all(v["MCU_TrqCmd"] == 0 and v["MCU_ModeReq"] == 0 for t, v in tail)
    t_last = cmds[live[-1]][0]
    assert tail[0][0] - t_last <= CYCLE_S + 0.002, tail[0][0] - t_last
    assert all(abs((b[0] - a[0]) - CYCLE_S) < 0.002 for a, b in zip(tail, tail[1:]))
