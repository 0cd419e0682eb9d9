"""python-can as a peer on the bench's bus (marked `bus`): natively over python-can's
udp_multicast interface (BSG_HIL_BUS=udp:...), in the VM over SocketCAN, the same test.

While `bsg-hil bench` runs, an independent python-can bus records every frame and, once the
engine runs, sends one BENCH_Control command (Stop). Checked: the peer received exactly what
the processes' own transmit counters say they sent, message by message; cantools decodes every
frame and its E2E CRC is right by an independent CRC; the command reached the ECU, which acted
on it (standby from then on).
"""

import json
import shutil
import subprocess
import threading
import time

import cantools
import can

from conftest import python_can_bus, run
from bsghil_tools import e2e
import pytest

pytestmark = pytest.mark.bus

STOP = 3  # BENCH_Control.Command: 1 StartEngine, 2 ReArm, 3 Stop


def test_a_python_can_peer_sees_every_frame_and_its_command_reaches_the_ecu(bsg_hil, root, bus):
    db = cantools.database.load_file(root / "dbc/bsg_p0.dbc")
    out = root / "target" / "bus-tests" / "peer"
    shutil.rmtree(out, ignore_errors=True)
    peer = python_can_bus(bus)
    cmd = db.get_message_by_name("BENCH_Control")
    seen, sent_cmd, stop = [], [], threading.Event()

    def listen():
        torque_frames = 0
        while not stop.is_set():
            m = peer.recv(0.05)
            if m is None or (m.arbitration_id == cmd.frame_id and not m.is_extended_id):
                continue  # nothing, or our own command (udp_multicast hands it back)
            seen.append(m)
            if m.arbitration_id == 0x100:
                torque_frames += 1
                # ~0.5 s into the run: the engine runs and speed control was released at 0.4 s.
                if torque_frames == 500 and not sent_cmd:
                    data = cmd.encode({"Command": STOP, "Argument": 0})
                    peer.send(can.Message(arbitration_id=cmd.frame_id, data=data, is_extended_id=False))
                    sent_cmd.append(time.time())

    th = threading.Thread(target=listen)
    th.start()
    try:
        p = run([str(bsg_hil), "bench", "config/engine-start.toml", "--iface", bus, "--out", str(out)],
                cwd=root, capture_output=True, text=True, timeout=600)
    finally:
        time.sleep(0.3)
        stop.set()
        th.join()
        peer.shutdown()
    assert p.returncode == 0, p.stdout + p.stderr
    assert sent_cmd, "the peer never saw 500 torque requests"
    # Every frame the processes sent reached the peer, message by message.
    sent = {}
    for rep in ("plant-report.json", "ecu-report.json"):
        for m in json.loads((out / rep).read_text())["node"]["tx"]:
            sent[m["message"]] = sent.get(m["message"], 0) + m["sent"]
    got = {}
    for m in seen:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        got[msg.name] = got.get(msg.name, 0) + 1
        # cantools decodes it, and the E2E CRC is right by an independent implementation.
        msg.decode(bytes(m.data), decode_choices=False)
        if msg.name != "BENCH_Control":
            assert e2e.check(db, msg, bytes(m.data)), (msg.name, bytes(m.data).hex())
    assert got == sent, (got, sent)
    # The command reached the ECU, and it acted on it.
    ecu = json.loads((out / "ecu-report.json").read_text())
    assert ecu["node"]["stats"]["commands"] == 1
    rows = [l.split(",") for l in (out / "ecu-trace.csv").read_text().splitlines()[1:]]
    states = [int(r[3]) for r in rows]
    # The last run of standby (0) began with the command, after the engine start; before it the
    # ECU was running (2), or in its safe state (4) if a stall of this host's scheduler cost it
    # its feedback (natively over UDP that happens; the process reports the missed deadlines).
    k = len(states) - 1
    while k > 0 and states[k - 1] == 0:
        k -= 1
    assert states[-1] == 0 and k > 0 and states[k - 1] in (2, 4), states[k - 2 : k + 1]
    assert 0.45 < float(rows[k][0]) < 0.8, rows[k]
    if states[k - 1] == 4:
        assert ecu["timing"]["missed_deadlines"] > 0 or json.loads((out / "plant-report.json").read_text())["timing"]["missed_deadlines"] > 0
