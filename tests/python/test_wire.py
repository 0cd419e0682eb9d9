"""The gateway's bus emulation (bsghil_tools.wire) against analytic expectations.

Runs natively (pure model, no CAN needed). Frame lengths are checked against the published
worst-case figures (Davis, Burns, Bril, Lukkien 2007: 135 bits for a standard 8-byte frame, 160
for an extended one) and against the Rust side's bus load of the bench DBC; arbitration order,
timing and flood occupancy against what the CAN protocol implies.
"""

import json
import subprocess

import cantools
import pytest

from bsghil_tools.wire import Flood, Wire, frame_bits


def test_frame_bits_match_the_published_worst_case():
    assert frame_bits(8) == 135 and frame_bits(8, extended=True) == 160
    assert frame_bits(0) == 55 and frame_bits(0, extended=True) == 80
    assert frame_bits(12) == frame_bits(8), "classic CAN: at most 8 bytes"


def test_bus_load_agrees_with_the_rust_side(bsg_hil, root):
    out = subprocess.run([str(bsg_hil), "dbc", "check", "--json", "dbc/bsg_p0.dbc"], cwd=root,
                         capture_output=True, text=True, check=True)
    rust = json.loads(out.stdout.splitlines()[0])
    db = cantools.database.load_file(root / "dbc/bsg_p0.dbc")
    bits_per_s = sum(frame_bits(m.length, m.is_extended_frame) / (m.cycle_time / 1000)
                     for m in db.messages if m.cycle_time)
    assert bits_per_s / 500e3 == pytest.approx(rust["bus_load_500k"], abs=5e-4)  # Rust rounds to 0.1 %
    assert bits_per_s / 1e6 == pytest.approx(rust["bus_load_1m"], abs=5e-4)


def test_a_lone_frame_takes_its_bit_time():
    w = Wire(500e3)
    assert w.offer(1.0, "a", 0x110, 8, False, "x")
    assert w.advance(0.999) == []
    [(t_end, p)] = w.advance(2.0)
    assert p == "x" and t_end == pytest.approx(1.0 + 135 / 500e3, abs=1e-12)


def test_pending_frames_go_out_back_to_back_lowest_id_first():
    w = Wire(1e6)
    # Three nodes ready at the same instant, a fourth frame shortly after the first started.
    w.offer(0.0, "n1", 0x310, 8, False, "0x310")
    w.offer(0.0, "n2", 0x100, 4, False, "0x100")
    w.offer(0.0, "n3", 0x110, 8, False, "0x110")
    w.offer(10e-6, "n4", 0x108, 4, False, "0x108")
    out = w.advance(1.0)
    assert [p for _, p in out] == ["0x100", "0x108", "0x110", "0x310"]
    ends = [t for t, _ in out]
    expect, t = [], 0.0
    for bits in (95, 95, 135, 135):
        t += bits / 1e6
        expect.append(t)
    assert ends == pytest.approx(expect, abs=1e-12)


def test_a_standard_frame_beats_an_extended_one_with_the_same_base_id():
    w = Wire(1e6)
    w.offer(0.0, "a", (0x100 << 18) | 1, 8, True, "ext")
    w.offer(0.0, "b", 0x100, 8, False, "std")
    assert [p for _, p in w.advance(1.0)] == ["std", "ext"]


def test_a_node_sends_in_order_and_refuses_beyond_its_queue():
    w = Wire(500e3, tx_queue_len=3)
    assert all(w.offer(0.0, "a", i, 8, False, i) for i in (0x300, 0x200, 0x100))
    assert not w.offer(0.0, "a", 0x050, 8, False, "late")
    assert w.stats.refused == 1
    assert [p for _, p in w.advance(1.0)] == [0x300, 0x200, 0x100]


@pytest.mark.parametrize("load", [0.3, 0.9, 0.95, 1.0])
def test_a_flood_alone_occupies_its_load(load):
    w = Wire(500e3)
    w.add_flood(Flood(can_id=0x001, dlc=8, load=load, start_s=0.0, end_s=1.0))
    w.advance(2.0)
    frame_s = 135 / 500e3
    # Every period one frame; the last one may start just before the end.
    assert w.stats.flood_busy_s == pytest.approx(load * 1.0, abs=frame_s)


def test_a_90_percent_flood_starves_the_bench_to_what_is_left():
    """Bench traffic at 1 kHz (ECU_TorqueReq, 4 bytes) against a 95 % flood of ID 0x001 at
    500 kbit/s: the wire is then full, the bench gets at most the 5 % left, its node's queue
    fills and refuses, and the frames that do get through waited far beyond the 5 ms timeout
    would allow at the queue's tail."""
    w = Wire(500e3, tx_queue_len=10)
    w.add_flood(Flood(can_id=0x001, dlc=8, load=0.95, start_s=0.1, end_s=0.2))
    delivered = []
    for k in range(300):
        t = k * 1e-3
        w.offer(t, "ecu", 0x100, 4, False, t)
        delivered += w.advance(t)
    delivered += w.advance(1.0)
    in_flood = [(te, t0) for te, t0 in delivered if 0.11 <= te <= 0.2]
    capacity = 0.05 * 500e3 / 95 * 0.09  # frames the 5 % leaves in 90 ms
    assert len(in_flood) <= capacity + 2
    assert w.stats.refused > 0
    assert max(te - t0 for te, t0 in in_flood) > 0.005
    before = [te - t0 for te, t0 in delivered if te < 0.1]
    assert max(before) == pytest.approx(95 / 500e3, abs=1e-9), "no flood: no wait"
    # Total occupancy during the flood never exceeds the wire: ends are strictly increasing
    # at least one frame time apart.
    ends = sorted(te for te, _ in delivered)
    assert all(b - a >= 95 / 500e3 - 1e-12 for a, b in zip(ends, ends[1:]))


def test_design_load_passes_a_50_percent_flood_without_loss():
    """The bench DBC's cyclic traffic (27.8 % at 1 Mbit/s) and a 50 % flood fit on the wire:
    nothing refused, and no frame waits longer than the response-time bound of Tindell's CAN
    analysis for the lowest-priority frame at the critical instant (every message released at
    once): w = one blocking frame + every release of the other messages and of the flood in w."""
    w = Wire(1e6)
    w.add_flood(Flood(can_id=0x001, dlc=8, load=0.5, start_s=0.0, end_s=1.0))
    msgs = [(0x100, 4, 1e-3), (0x108, 4, 10e-3), (0x110, 8, 1e-3), (0x120, 8, 10e-3),
            (0x200, 8, 20e-3), (0x210, 4, 20e-3), (0x310, 8, 10e-3)]
    events = sorted((k * c, i, d) for i, d, c in msgs for k in range(int(1.0 / c)))
    for t, i, d in events:
        w.advance(t)
        assert w.offer(t, i, i, d, False, i)
    w.advance(2.0)
    assert w.stats.refused == 0
    # Each other message (and the flood, period 270 us) interferes once per release in w.
    inter = [(frame_bits(d) / 1e6, c) for i, d, c in msgs if i != 0x310] + [(135e-6, 135e-6 / 0.5)]
    bound = 0.0
    for _ in range(100):
        bound = 135e-6 + sum((int(bound / t) + 1) * c for c, t in inter)  # + one blocking frame
    others_s = sum(c for c, _ in inter[:-1])
    assert w.stats.max_wait_s <= bound, (w.stats.max_wait_s, bound)
    assert w.stats.max_wait_s > others_s, "the critical instant must make the last frame wait"
