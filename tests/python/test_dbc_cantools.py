"""cantools as the independent reference for the Rust DBC codec.

For every message of the bench DBC and of foreign DBCs (Motorola, signed, float, extended IDs,
multiplexed), random in-range values are encoded by cantools; `bsg-hil dbc decode` must give the
same physical values to the signal's resolution, and for the bench DBC `bsg-hil dbc encode --raw`
must give the same bytes. The E2E CRC that `dbc encode` fills in is checked against an
independent bitwise CRC-8 SAE J1850.
"""

import json
import random
import subprocess
import sys

import cantools
import pytest

from bsghil_tools import e2e

DBCS = ["dbc/bsg_p0.dbc", "tests/dbc/foreign_mixed.dbc", "tests/dbc/foreign_j1939.dbc"]


def random_value(sig, rng):
    """A random physical value inside the signal's range and representable in its bits."""
    if sig.is_float:
        lo, hi = (sig.minimum, sig.maximum) if sig.minimum is not None else (-1e3, 1e3)
        v = rng.uniform(lo, hi)
        return float(__import__("struct").unpack("f", __import__("struct").pack("f", v))[0]) if sig.length == 32 else v
    raw_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    raw_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    lo, hi = raw_lo, raw_hi
    if sig.minimum is not None and sig.maximum is not None and not (sig.minimum == 0 and sig.maximum == 0):
        lo = max(lo, int(-(-((sig.minimum - sig.offset) / sig.scale) // 1)))  # ceil
        hi = min(hi, int(((sig.maximum - sig.offset) / sig.scale) // 1))  # floor
    raw = rng.randint(lo, hi)
    return raw * sig.scale + sig.offset


def decode_with_bsg_hil(bsg_hil, root, dbc, frames):
    out = subprocess.run(
        [str(bsg_hil), "dbc", "decode", "--dbc", dbc, *frames],
        cwd=root, capture_output=True, text=True, check=True,
    )
    return [json.loads(line) for line in out.stdout.splitlines()]


def frame_text(msg, data):
    ident = f"{msg.frame_id:08X}" if msg.is_extended_frame else f"{msg.frame_id:03X}"
    return f"{ident}#{data.hex().upper()}"


@pytest.mark.parametrize("dbc", DBCS)
def test_decode_matches_cantools(bsg_hil, root, dbc):
    db = cantools.database.load_file(root / dbc)
    rng = random.Random(20261214)
    frames, expected = [], []
    for msg in db.messages:
        for _ in range(25):
            if msg.is_multiplexed():
                mux = msg.signal_tree[0]
                (mux_name, branches), = mux.items()
                sel = rng.choice(sorted(branches))
                names = {mux_name} | {s for s in branches[sel]} | {s for s in msg.signal_tree[1:] if isinstance(s, str)}
                values = {s.name: random_value(s, rng) for s in msg.signals if s.name in names}
                values[mux_name] = sel
            else:
                values = {s.name: random_value(s, rng) for s in msg.signals}
            data = msg.encode(values, scaling=True, strict=True)
            frames.append(frame_text(msg, data))
            expected.append((msg, values))
    got = decode_with_bsg_hil(bsg_hil, root, dbc, frames)
    assert len(got) == len(expected)
    checked = 0
    for g, (msg, values) in zip(got, expected):
        assert g["message"] == msg.name, g
        for name, v in values.items():
            sig = msg.get_signal_by_name(name)
            tol = 1e-6 * max(1.0, abs(v)) if sig.is_float else abs(sig.scale) / 2 + 1e-9 * max(1.0, abs(v))
            assert abs(g["signals"][name] - v) <= tol, (msg.name, name, g["signals"][name], v)
            checked += 1
    assert checked > 100


def test_encode_raw_gives_cantools_bytes(bsg_hil, root):
    dbc = "dbc/bsg_p0.dbc"
    db = cantools.database.load_file(root / dbc)
    rng = random.Random(7)
    for msg in db.messages:
        for _ in range(10):
            values = {s.name: random_value(s, rng) for s in msg.signals}
            want = msg.encode(values, scaling=True, strict=True)
            args = [f"{k}={v!r}" for k, v in values.items()]
            out = subprocess.run(
                [str(bsg_hil), "dbc", "encode", "--dbc", dbc, "--raw", msg.name, *args],
                cwd=root, capture_output=True, text=True, check=True,
            )
            assert out.stdout.strip() == frame_text(msg, want), (msg.name, values)


def test_encode_fills_the_e2e_crc_like_the_independent_reference(bsg_hil, root):
    dbc = "dbc/bsg_p0.dbc"
    db = cantools.database.load_file(root / dbc)
    msg = db.get_message_by_name("ECU_TorqueReq")
    for counter in (0, 7, 15):
        values = {"OpMode": 2, "Enable": 1, "TorqueReq": -12.34, "Counter": counter, "CRC": 0}
        want = e2e.protect(db, msg, values, counter)
        out = subprocess.run(
            [str(bsg_hil), "dbc", "encode", "--dbc", dbc, "ECU_TorqueReq", "OpMode=TorqueControl",
             "Enable=1", "TorqueReq=-12.34", f"Counter={counter}"],
            cwd=root, capture_output=True, text=True, check=True,
        )
        assert out.stdout.strip() == frame_text(msg, want)
        assert e2e.check(db, msg, bytes.fromhex(out.stdout.strip().split("#")[1]))
        # bsg-hil's own decode agrees the CRC is right.
        g = decode_with_bsg_hil(bsg_hil, root, dbc, [out.stdout.strip()])[0]
        assert g["e2e_crc_ok"] is True and g["labels"]["OpMode"] == "TorqueControl"


def test_crc_reference_check_value():
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B


def test_cantools_dump_shows_the_cycle_times_dbc_check_does(bsg_hil, root):
    dbc = "dbc/bsg_p0.dbc"
    dump = subprocess.run([sys.executable, "-m", "cantools", "dump", dbc], cwd=root, capture_output=True, text=True)
    assert dump.returncode == 0, dump.stderr
    ours = json.loads(subprocess.run(
        [str(bsg_hil), "dbc", "check", "--json", dbc], cwd=root, capture_output=True, text=True, check=True
    ).stdout)
    db = cantools.database.load_file(root / dbc)
    for m in ours["messages"]:
        cm = db.get_message_by_name(m["name"])
        assert cm.cycle_time == (None if m["cycle_ms"] is None else int(m["cycle_ms"])), m["name"]
        if cm.cycle_time:
            assert f"Cycle time:     {cm.cycle_time} ms" in dump.stdout
