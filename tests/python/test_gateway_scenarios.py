"""The fault gateway refuses or runs, never dies silently (native: python-can's virtual bus).

- every malformed scenario of a table is refused at load by ``python -m bsghil_tools.gateway``
  with exit 2 and the key named, before any bus is opened;
- an exception in a forwarding thread stops the gateway with exit 1 and the traceback;
- ``corrupt`` with a list of bit positions flips exactly those, with a number flips that many
  random bits of each frame (from ``seed``); ``reorder`` swaps a frame with the next of its
  message; ``replay`` resends a captured frame later, byte for byte.
"""

import json
import re
import subprocess
import sys
import threading
import time

import can
import cantools
import pytest

from bsghil_tools import e2e, gateway

DBC = "dbc/bsg_p0.dbc"

# (scenario text, what the error must name)
MALFORMED = [
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\n', "'at_s': missing"),
    ('[[fault]]\nkind = "dorp"\nmessage = "INV_Status"\nat_s = 0.1\n', "key 'kind'"),
    ('[[fault]]\nkind = "drop"\nmessage = "NoSuch"\nat_s = 0.1\n', "key 'message': 'NoSuch' is not in the DBC"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = -1\n', "key 'at_s'"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = "soon"\n', "key 'at_s'"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = 0.1\nbogus = 1\n', "key 'bogus': unknown for drop"),
    ('[[fault]]\nkind = "delay"\nmessage = "INV_Status"\nat_s = 0.1\n', "key 'delay_s': missing"),
    ('[[fault]]\nkind = "delay"\nmessage = "INV_Status"\nat_s = 0.1\ndelay_s = -0.002\n', "key 'delay_s'"),
    ('[[fault]]\nkind = "corrupt"\nmessage = "INV_Status"\nat_s = 0.1\nbits = [64]\n', "key 'bits'"),
    ('[[fault]]\nkind = "corrupt"\nmessage = "INV_Status"\nat_s = 0.1\nbits = 0\n', "key 'bits'"),
    ('[[fault]]\nkind = "corrupt"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\nbits = [33]\n', "key 'bits'"),
    ('[[fault]]\nkind = "corrupt"\nmessage = "INV_Status"\nat_s = 0.1\nbits = "17"\n', "key 'bits'"),
    ('[[fault]]\nkind = "override"\nmessage = "INV_Status"\nat_s = 0.1\nsignal = "Nope"\nvalue = 1\n', "key 'signal'"),
    ('[[fault]]\nkind = "override"\nmessage = "INV_Status"\nat_s = 0.1\nsignal = "BsgSpeed"\nvalue = 1e9\n', "key 'value'"),
    ('[[fault]]\nkind = "override"\nmessage = "INV_Status"\nat_s = 0.1\nsignal = "BsgSpeed"\nvalue = nan\n', "key 'value'"),
    ('[[fault]]\nkind = "inject"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\nsignals = { Torque = 1 }\n', "key 'signals.Torque'"),
    ('[[fault]]\nkind = "inject"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\ne2e = "maybe"\n', "key 'e2e'"),
    ('[[fault]]\nkind = "inject"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\ndirection = "a_to_b"\n', "key 'direction'"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = 0.1\ndirection = "to_b"\n', "key 'direction'"),
    ('[[fault]]\nkind = "dlc"\nmessage = "INV_Status"\nat_s = 0.1\ndlc = 9\n', "key 'dlc'"),
    ('[[fault]]\nkind = "counter_jump"\nmessage = "INV_Status"\nat_s = 0.1\njump = 2.5\n', "key 'jump'"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = 0.1\ncount = 0\n', "key 'count'"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = 0.1\ncount = 2\nduration_s = 1\n', "key 'count'"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = 0.1\nprobability = 1.5\n', "key 'probability'"),
    ('[[fault]]\nkind = "flood"\nat_s = 0.1\nload = 0.5\nduration_s = 0.1\n', "key 'load'"),
    ('[bus]\nbitrate = 500000\n[[fault]]\nkind = "flood"\nat_s = 0.1\nload = 2\nduration_s = 0.1\n', "key 'load'"),
    ('[bus]\nbitrate = -1\n', "key 'bitrate'"),
    ('[bus]\nbitrate = 500000\nspeed = 1\n', "key 'speed'"),
    ('[[fault]]\nkind = "random"\nat_s = 0.1\nrate_hz = 100\n', "key 'duration_s'"),
    # Sources on the wire, not frames to pick from: a probability would be ignored.
    ('[[fault]]\nkind = "random"\nat_s = 0.1\nrate_hz = 100\ncount = 5\nprobability = 0.5\n', "key 'probability': unknown for random"),
    ('[bus]\nbitrate = 500000\n[[fault]]\nkind = "flood"\nat_s = 0.1\nload = 0.5\nduration_s = 0.1\nprobability = 0.5\n', "key 'probability': unknown for flood"),
    ('[bus]\nbitrate = 500000\n[[fault]]\nkind = "flood"\nat_s = 0.1\nload = 0.5\ncount = 3\n', "key 'count': unknown for flood"),
    ('[[fault]]\nkind = "replay"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\nreplay_after_s = 0\n', "key 'replay_after_s'"),
    ('[[fault]]\nkind = "reorder"\nmessage = "INV_Status"\nat_s = 0.1\nsignal = "BsgSpeed"\n', "key 'signal': unknown for reorder"),
    ('[fault]\nkind = "drop"\n', "array of tables"),
    ('[[fault]]\nkind = ["drop"]\nmessage = "INV_Status"\nat_s = 0.1\n', "key 'kind'"),
    ('[[fault]]\nkind = "bad_crc"\nmessage = "BENCH_Control"\nat_s = 0.1\n', "has no E2E counter and checksum"),
    ('[[fault]]\nkind = "inject"\nmessage = "BENCH_Control"\nat_s = 0.1\ne2e = "bad_crc"\n', "key 'e2e'"),
    ('[[fault]]\nkind = "inject"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\nduration_s = 1\n', "key 'duration_s': unknown for inject"),
    ('[[fault]]\nkind = "drop"\nmessage = "INV_Status"\nat_s = 0.1\n[extra]\n', "unknown table"),
    # Faults that would change nothing they name.
    ('[[fault]]\nkind = "corrupt"\nmessage = "INV_Status"\nat_s = 0.1\nbits = [3, 3]\n', "key 'bits': bit 3 given twice"),
    ('[[fault]]\nkind = "override"\nmessage = "INV_Status"\nat_s = 0.1\nsignal = "CRC"\nvalue = 0\n', "key 'signal': CRC is INV_Status's E2E"),
    ('[[fault]]\nkind = "stuck"\nmessage = "INV_Status"\nat_s = 0.1\nsignal = "CRC"\n', "key 'signal': CRC is INV_Status's E2E"),
    ('[[fault]]\nkind = "inject"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\nsignals = { Counter = 9 }\n', "key 'signals.Counter'"),
    ('[[fault]]\nkind = "dlc"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\ndlc = 4\n', "key 'dlc': 4 is ECU_TorqueReq's own length"),
    ('[[fault]]\nkind = "inject"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\nevery_s = 0.01\n', "key 'every_s'"),
]


@pytest.mark.parametrize("text,needle", MALFORMED, ids=[m[1] for m in MALFORMED])
def test_malformed_scenarios_exit_2_naming_the_key(root, tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    p = subprocess.run(
        [sys.executable, "-m", "bsghil_tools.gateway", "--a", "nowhere0", "--b", "nowhere1", "--dbc", DBC,
         "--scenario", str(f), "--log", str(tmp_path / "log.jsonl"), "--duration-s", "1"],
        cwd=root, capture_output=True, text=True, timeout=60,
    )
    assert p.returncode == 2, p.stderr
    assert str(f) in p.stderr and needle in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def rust_needle(needle):
    """What bsg-hil must name for a case: the key the gateway names (its wording of the rest
    differs), or the structural error."""
    m = re.search(r"key '([^']+)'", needle)
    if m:
        return f"key '{m.group(1)}'"
    return {"has no E2E counter and checksum": "key 'kind'"}.get(needle, needle)


@pytest.mark.parametrize("text,needle", MALFORMED, ids=[m[1] for m in MALFORMED])
def test_the_offline_gateway_refuses_the_same_scenarios(bsg_hil, root, tmp_path, text, needle):
    """`bsg-hil sim --faults` reads the same files by the same rules: each malformed scenario
    refused with exit 2, the file and the key named, before anything runs."""
    f = tmp_path / "bad.toml"
    f.write_text(text)
    p = subprocess.run([str(bsg_hil), "sim", "config/engine-start.toml", "--faults", str(f), "--out", str(tmp_path / "o")],
                       cwd=root, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert str(f) in p.stderr and rust_needle(needle) in p.stderr, p.stderr
    assert "panicked" not in p.stderr and not (tmp_path / "o").exists()


def test_the_shipped_fault_scenarios_load(root):
    db = cantools.database.load_file(root / DBC)
    files = sorted((root / "tests" / "faults").rglob("*.toml"))
    assert len(files) >= 10
    for f in files:
        gateway.load_scenario(f, db)


def test_e2e_faults_need_what_they_work_on(root, tmp_path):
    # A 3-bit counter: a jump of 7 is fine, 8 is a whole turn (refused); the bench's DBC loads.
    text = (root / DBC).read_text().replace("SG_ Counter : 8|4@1+ (1,0) [0|15] \"\" INV",
                                            "SG_ Counter : 8|3@1+ (1,0) [0|7] \"\" INV")
    assert "8|3@1+" in text
    dbc = tmp_path / "narrow.dbc"
    dbc.write_text(text)
    narrow = cantools.database.load_file(dbc)
    f = tmp_path / "jump.toml"
    f.write_text('[[fault]]\nkind = "counter_jump"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\njump = 8\n')
    with pytest.raises(gateway.ScenarioError, match="key 'jump': 8 is a turn or more of ECU_TorqueReq's counter"):
        gateway.load_scenario(f, narrow)
    gateway.load_scenario(f, cantools.database.load_file(root / DBC))
    f.write_text('[[fault]]\nkind = "counter_jump"\nmessage = "ECU_TorqueReq"\nat_s = 0.1\njump = 7\n')
    gateway.load_scenario(f, narrow)
    # The vendor's messages carry no E2E attributes: with --dbc alone there is nothing to break;
    # with the scenario's [bus.e2e] (its xor checksum and alive counter) there is.
    vendor, per_file = gateway.load_dbc([root / "dbc/bsg_p0.dbc", root / "dbc/examples/acme_bsg48_mcu.dbc"])
    # The bench's messages keep the E2E of their own file's attributes beside the vendor's.
    specs = gateway.e2e_specs(per_file, {"MCU_Command": {"scheme": "xor", "checksum": "MCU_Command.MCU_Chks"}})
    assert specs["ECU_TorqueReq"] is not None and specs["ECU_TorqueReq"].crc_byte == 0
    assert specs["MCU_Command"].scheme == "xor" and specs["MCU_Command"].crc_byte == 7
    assert specs["MCU_Status1"] is None
    f.write_text('[[fault]]\nkind = "bad_crc"\nmessage = "MCU_Command"\nat_s = 0.1\n')
    with pytest.raises(gateway.ScenarioError, match="MCU_Command has no E2E counter and checksum"):
        gateway.load_scenario(f, vendor)
    counter_only = gateway.e2e_specs(vendor, {"MCU_Command": {"scheme": "counter", "counter": "MCU_AliveCnt"}}, "x.toml")
    with pytest.raises(gateway.ScenarioError, match=r"MCU_Command's E2E \(counter\) has no checksum"):
        gateway.load_scenario(f, vendor, counter_only)
    with pytest.raises(gateway.ScenarioError, match=r"x.toml: \[bus.e2e.MCU_Command\]: key 'checksum': .* no signal 'Nope'"):
        gateway.e2e_specs(vendor, {"MCU_Command": {"scheme": "xor", "checksum": "Nope"}}, "x.toml")


def vendor_frames(bsg_hil, root, n, period=0.02):
    """MCU_Command frames as bsg-hil encodes them under config/vendor-inverter.toml (xor
    checksum over bytes 0..6 from 0xFF, Motorola 4-bit alive counter): torque k, counter k."""
    out = []
    for k in range(n):
        p = subprocess.run([str(bsg_hil), "dbc", "encode", "--config", "config/vendor-inverter.toml", "MCU_Command",
                            f"MCU_TrqCmd={k}", f"MCU_AliveCnt={k % 16}", "MCU_ModeReq=2"],
                           cwd=root, capture_output=True, text=True, check=True)
        ident, data = p.stdout.strip().split("#")
        out.append((period, can.Message(arbitration_id=int(ident, 16), is_extended_id=True, data=bytes.fromhex(data))))
    return out


def test_with_a_vendor_config_the_gateway_writes_the_vendors_e2e(bsg_hil, root, tmp_path):
    """--config config/vendor-inverter.toml: the faults work on the vendor's own scheme (an xor
    checksum and a Motorola counter, which the bench's CRC-8 and Intel counter would corrupt).
    bsg-hil's own decoder judges what came out: an override keeps a valid checksum and its
    counter, a counter jump of 3 is a valid frame three ahead, a broken checksum is broken, and
    every other frame passes byte for byte."""
    sent = vendor_frames(bsg_hil, root, 30)
    scenario = (
        '[[fault]]\nkind = "override"\nmessage = "MCU_Command"\nsignal = "MCU_TrqCmd"\nvalue = 42\nat_s = 0.1\ncount = 2\n'
        '[[fault]]\nkind = "counter_jump"\nmessage = "MCU_Command"\njump = 3\nat_s = 0.25\n'
        '[[fault]]\nkind = "bad_crc"\nmessage = "MCU_Command"\nat_s = 0.4\n'
        # An override of the counter itself: that counter, the checksum made valid over it.
        '[[fault]]\nkind = "override"\nmessage = "MCU_Command"\nsignal = "MCU_AliveCnt"\nvalue = 3\nat_s = 0.5\n'
    )
    rc, got, events = run_gateway(root, tmp_path, "vendor", scenario, sent, duration_s=1.5,
                                  source=["--config", "config/vendor-inverter.toml", "--bsg-hil", str(bsg_hil)])
    assert rc == 0
    assert len(got) == len(sent), (len(got), len(sent))
    lines = "\n".join(f"{m.arbitration_id:08X}#{bytes(m.data).hex().upper()}" for m in got) + "\n"
    p = subprocess.run([str(bsg_hil), "dbc", "decode", "--config", "config/vendor-inverter.toml"], input=lines,
                       cwd=root, capture_output=True, text=True, check=True)
    dec = [json.loads(l) for l in p.stdout.splitlines()]
    assert len(dec) == len(got)
    by_kind = {}
    for ev in events:
        by_kind.setdefault(ev["kind"], []).append(ev)
    assert [len(by_kind.get(k, [])) for k in ("override", "counter_jump", "bad_crc")] == [3, 1, 1], events
    changed = []
    for k, ((_, want), m, d) in enumerate(zip(sent, got, dec)):
        if bytes(m.data) == bytes(want.data):
            assert d["e2e_crc_ok"], k
            continue
        changed.append(k)
        sig = d["signals"]
        if sig["MCU_TrqCmd"] == 42:
            assert d["e2e_crc_ok"] and sig["MCU_AliveCnt"] == k % 16, (k, d)
        elif d["e2e_crc_ok"] and sig["MCU_AliveCnt"] == 3 and k > 20:
            assert sig["MCU_TrqCmd"] == k, (k, d)
        elif sig["MCU_AliveCnt"] == (k + 3) % 16:
            assert d["e2e_crc_ok"] and sig["MCU_TrqCmd"] == k, (k, d)
        else:
            assert not d["e2e_crc_ok"] and sig["MCU_TrqCmd"] == k and sig["MCU_AliveCnt"] == k % 16, (k, d)
    assert len(changed) == 5, changed


class Peer:
    """Both sides of a gateway on python-can's virtual bus: frames sent on one, read on the other."""

    def __init__(self, tag):
        self.a = can.Bus(interface="virtual", channel=f"{tag}-a")
        self.b = can.Bus(interface="virtual", channel=f"{tag}-b")

    def close(self):
        self.a.shutdown()
        self.b.shutdown()


def run_gateway(root, tmp_path, tag, scenario, frames, duration_s=1.5, source=None):
    """Runs the gateway (in this process, virtual buses) on ``scenario``; sends ``frames`` (a
    list of (delay, can.Message)) from the ECU's side; returns (exit code, frames the plant's
    side got, log events). ``source``: the DBC arguments (default ``--dbc`` the bench's)."""
    source = source or ["--dbc", str(root / DBC)]
    f = tmp_path / f"{tag}.toml"
    f.write_text(scenario)
    log = tmp_path / f"{tag}.jsonl"
    peer = Peer(tag)
    result = {}

    def gw():
        result["rc"] = gateway.main(["--a", f"{tag}-a", "--b", f"{tag}-b", "--interface", "virtual", *source,
                                     "--scenario", str(f), "--log", str(log),
                                     "--duration-s", str(duration_s)])

    th = threading.Thread(target=gw)
    th.start()
    time.sleep(0.3)
    for d, m in frames:
        time.sleep(d)
        peer.a.send(m)
    got = []
    t_end = time.monotonic() + duration_s + 1
    while time.monotonic() < t_end:
        m = peer.b.recv(timeout=0.05)
        if m is not None:
            got.append(m)
    th.join(timeout=10)
    peer.close()
    events = [json.loads(l) for l in log.read_text().splitlines()] if log.exists() else []
    return result.get("rc"), got, events


def torque_frames(db, n, period=0.005):
    m = db.get_message_by_name("ECU_TorqueReq")
    from bsghil_tools import e2e
    spec = e2e.e2e_spec(m, db)
    out = []
    for k in range(n):
        data = bytearray(m.encode({"TorqueReq": k, "OpMode": 2, "Enable": 1, "Counter": k % 16, "CRC": 0}))
        data[spec.crc_byte] = e2e.frame_crc(spec, bytes(data))
        out.append((period, can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=bytes(data))))
    return out


def test_a_thread_exception_stops_the_gateway_with_exit_1(root, tmp_path, monkeypatch, capsys):
    db = cantools.database.load_file(root / DBC)

    def broken(self, direction, frame):
        raise RuntimeError("induced failure in transform")

    monkeypatch.setattr(gateway.Gateway, "transform", broken)
    rc, got, _ = run_gateway(root, tmp_path, "boom", '[[fault]]\nkind = "drop"\nmessage = "ECU_TorqueReq"\nat_s = 10\n',
                             torque_frames(db, 5), duration_s=3)
    err = capsys.readouterr().err
    assert rc == 1 and "induced failure in transform" in err and "forwarding a_to_b" in err, err


def test_a_replay_that_captured_nothing_voids_the_run(root, tmp_path, capsys):
    db = cantools.database.load_file(root / DBC)
    rc, got, ev = run_gateway(root, tmp_path, "nocap", '[[fault]]\nkind = "replay"\nmessage = "ECU_EngineCmd"\nat_s = 0\nreplay_after_s = 0.2\n',
                              torque_frames(db, 3), duration_s=2)
    err = capsys.readouterr().err
    assert rc == 1 and "no frame of ECU_EngineCmd was captured" in err, err


def test_corrupt_reorder_and_replay_do_what_they_say(root, tmp_path):
    db = cantools.database.load_file(root / DBC)
    frames = torque_frames(db, 8)
    sent = [bytes(m.data) for _, m in frames]
    # Listed bits: exactly those flipped, in the first frame only.
    rc, got, ev = run_gateway(root, tmp_path, "bits", '[[fault]]\nkind = "corrupt"\nmessage = "ECU_TorqueReq"\nat_s = 0\nbits = [0, 9, 31]\n', frames)
    assert rc == 0 and len(got) == 8
    diff = int.from_bytes(bytes(a ^ b for a, b in zip(got[0].data, sent[0])), "little")
    assert diff == (1 << 0) | (1 << 9) | (1 << 31) and [bytes(m.data) for m in got[1:]] == sent[1:]
    # A number: that many random bits of each of 3 frames, as logged.
    rc, got, ev = run_gateway(root, tmp_path, "nbits", '[[fault]]\nkind = "corrupt"\nmessage = "ECU_TorqueReq"\nat_s = 0\ncount = 3\nbits = 2\nseed = 7\n', frames)
    assert rc == 0 and len(got) == 8
    for k in range(3):
        d = int.from_bytes(bytes(a ^ b for a, b in zip(got[k].data, sent[k])), "little")
        assert bin(d).count("1") == 2 and d == sum(1 << b for b in ev[k]["bits"])
    assert [bytes(m.data) for m in got[3:]] == sent[3:]
    # Reorder: frame 0 held, sent after frame 1.
    rc, got, ev = run_gateway(root, tmp_path, "reorder", '[[fault]]\nkind = "reorder"\nmessage = "ECU_TorqueReq"\nat_s = 0\n', frames)
    assert rc == 0 and [bytes(m.data) for m in got] == [sent[1], sent[0]] + sent[2:]
    # count = 2: two swaps; a later fault on the frame changes the current one, not the held.
    rc, got, ev = run_gateway(root, tmp_path, "reorder2",
                              '[[fault]]\nkind = "reorder"\nmessage = "ECU_TorqueReq"\nat_s = 0\ncount = 2\n'
                              '[[fault]]\nkind = "corrupt"\nmessage = "ECU_TorqueReq"\nat_s = 0\ncount = 1\nbits = [0]\n', frames)
    flipped = bytes([sent[1][0] ^ 1]) + sent[1][1:]
    assert rc == 0 and [bytes(m.data) for m in got] == [flipped, sent[0], sent[3], sent[2]] + sent[4:], \
        [bytes(m.data).hex() for m in got]
    # Replay: the first frame at or after at_s, resent later byte for byte, twice.
    rc, got, ev = run_gateway(root, tmp_path, "replay", '[[fault]]\nkind = "replay"\nmessage = "ECU_TorqueReq"\nat_s = 0\nreplay_after_s = 0.2\ncount = 2\nevery_s = 0.01\n', frames)
    assert rc == 0 and len(got) == 10
    replays = [e for e in ev if e["kind"] == "replay"]
    assert len(replays) == 2 and all(bytes.fromhex(e["data"]) == sent[0] for e in replays)
    assert sum(bytes(m.data) == sent[0] for m in got) == 3


def test_a_wrong_counter_inject_is_never_the_next_counter(root, tmp_path):
    """e2e = "wrong_counter": 7 ahead of the last counter seen; on a 1-bit counter 7 ahead is
    the next value (a valid frame), so there the last one again (a repeat, which a receiver
    rejects)."""
    db, per_file = gateway.load_dbc([root / "dbc/examples/acme_bsg48_mcu.dbc"])
    tables = {"MCU_Status1": {"scheme": "counter", "counter": "MCU_FltFlag"},
              "MCU_Command": {"scheme": "xor", "counter": "MCU_AliveCnt", "checksum": "MCU_Chks", "init": 255,
                              "bytes": [0, 7]}}
    specs = gateway.e2e_specs(per_file, tables, "x.toml")
    faults = [{"kind": "inject", "message": "MCU_Status1", "at_s": 0.1, "e2e": "wrong_counter", "direction": "to_a"},
              {"kind": "inject", "message": "MCU_Command", "at_s": 0.1, "e2e": "wrong_counter"}]
    with open(tmp_path / "log.jsonl", "w") as log:
        gw = gateway.Gateway("wc-a", "wc-b", db, faults, log, interface="virtual", specs=specs)
        try:
            for last in (0, 1):
                gw.counters[("b_to_a", "MCU_Status1")] = last
                frame, _ = gw.inject_frame(0, faults[0], db.get_message_by_name("MCU_Status1"))
                assert gw.counter_of(db.get_message_by_name("MCU_Status1"), bytearray(frame.data)) == last
            for last in (0, 9, 15):
                gw.counters[("a_to_b", "MCU_Command")] = last
                m = db.get_message_by_name("MCU_Command")
                frame, _ = gw.inject_frame(1, faults[1], m)
                assert gw.counter_of(m, bytearray(frame.data)) == (last + 7) % 16
                assert e2e.frame_crc(specs["MCU_Command"], bytes(frame.data)) == frame.data[7]
        finally:
            for b in gw.bus.values():
                b.shutdown()


def test_faults_on_the_same_frames_act_in_file_order(root, tmp_path):
    """As the offline hub (tests/faults_offline.rs, the same case): each fault works on what the
    one before it made. A bit of TorqueReq flipped, then TorqueReq overridden: the override
    rewrites the signal and the checksum, a valid frame; overridden, then flipped: a broken one."""
    db = cantools.database.load_file(root / DBC)
    m = db.get_message_by_name("ECU_TorqueReq")
    spec = e2e.e2e_spec(m, db)
    frames = torque_frames(db, 6)
    ov = '[[fault]]\nkind = "override"\nmessage = "ECU_TorqueReq"\nat_s = 0\ncount = 3\nsignal = "TorqueReq"\nvalue = 12.5\n'
    flip = '[[fault]]\nkind = "corrupt"\nmessage = "ECU_TorqueReq"\nat_s = 0\ncount = 3\nbits = [16]\n'

    def verdicts(tag, text):
        rc, got, _ = run_gateway(root, tmp_path, tag, text, frames)
        assert rc == 0 and len(got) == 6, (rc, len(got))
        return [(e2e.frame_crc(spec, bytes(g.data)) == g.data[spec.crc_byte],
                 m.decode(bytes(g.data))["TorqueReq"]) for g in got[:3]]

    assert verdicts("flip-then-ov", flip + ov) == [(True, 12.5)] * 3
    broken = verdicts("ov-then-flip", ov + flip)
    assert all(not ok and abs(abs(v - 12.5) - 0.01) < 1e-9 for ok, v in broken), broken  # bit 16: one LSB
