"""The frame format (CAN FD, bit-rate switch) as the fault gateway reads a DBC is the bench's:
`bsg-hil dbc check --json` against `gateway.is_fd` / `gateway.brs`, on a DBC with an 8-byte FD
message (VFrameFormat 14), a 12-byte one with CANFD_BRS 0 and a classic one; and cantools'
own `is_fd` where it has one (the 8-byte FD message)."""

import json
import pathlib
import subprocess

from bsghil_tools import gateway

DBC = pathlib.Path(__file__).resolve().parents[1] / "dbc" / "can_fd_formats.dbc"


def test_the_gateway_reads_the_frame_format_as_the_bench(bsg_hil):
    out = subprocess.run([str(bsg_hil), "dbc", "check", "--json", str(DBC)],
                         capture_output=True, text=True, check=True)
    bench = {m["name"]: (m["fd"], m["brs"]) for m in json.loads(out.stdout)["messages"]}
    assert bench == {"M1": (True, True), "M2": (True, False), "M3": (False, False)}
    db, _ = gateway.load_dbc([str(DBC)])
    for m in db.messages:
        fd = gateway.is_fd(db, m)
        assert (fd, fd and gateway.brs(db, m)) == bench[m.name], m.name
    assert db.get_message_by_name("M1").is_fd
