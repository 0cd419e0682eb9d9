"""Replay a recorded bench log to one node, to reproduce what it saw (a failure, a fault).

    python -m bsghil_tools.replay target/bench/candump.log --iface vcan0 --to ECU \\
        [--from-iface vcan0] [--dbc dbc/bsg_p0.dbc] [--start-from-stdin]

Reads a candump ``-l`` log (the bench's ``candump.log``; python-can's reader), keeps the frames
the node ``--to`` received: those recorded on ``--from-iface`` (default: every interface; with a
gateway between ECU and plant, pick the ECU's side, where the faults are already applied) whose
DBC sender is not that node (unknown IDs are kept: they were on the bus). It then sends them on
``--iface`` with their recorded spacing: the first kept frame at the start, every later one at
the start plus its recorded offset, on absolute deadlines (a late frame does not shift the rest).

Start the node under test first (``bsg-hil ecu --config ... --start-from-stdin``) and give both
the same start time: with ``--start-from-stdin`` the replay prints ``READY`` and reads a
CLOCK_MONOTONIC time in ns (what ``bsg-hil`` takes); otherwise it starts 0.1 s after loading.
Prints a JSON summary on stderr: frames sent, how late the sends were (p50, p99, max).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import can
import cantools


def select(log_path, db, to_node, from_iface=None):
    """[(t_rel_s, can.Message)] of the frames ``to_node`` received, in recorded order."""
    senders = {m.frame_id: set(m.senders) for m in db.messages}
    out = []
    t0 = None
    for msg in can.CanutilsLogReader(log_path):
        if from_iface is not None and msg.channel != from_iface:
            continue
        if msg.is_error_frame or to_node in senders.get(msg.arbitration_id, set()):
            continue
        if t0 is None:
            t0 = msg.timestamp
        # CAN FD frames stay CAN FD, bit-rate switch included (candump's ID##<flags><data>).
        out.append((msg.timestamp - t0, can.Message(arbitration_id=msg.arbitration_id,
                                                    is_extended_id=msg.is_extended_id, data=msg.data,
                                                    is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)))
    return out


def sleep_until_ns(t_ns):
    while True:
        left = t_ns - time.monotonic_ns()
        if left <= 0:
            return
        if left > 300_000:
            time.sleep((left - 200_000) * 1e-9)


def replay(bus, frames, start_ns):
    late = []
    for t_rel, msg in frames:
        due = start_ns + int(t_rel * 1e9)
        sleep_until_ns(due)
        late.append(time.monotonic_ns() - due)
        try:
            bus.send(msg)
        except can.CanError as e:
            print(f"replay: send failed: {e}", file=sys.stderr)
    return late


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bsghil_tools.replay", description=__doc__.splitlines()[0])
    ap.add_argument("log", help="candump -l log (the bench's candump.log)")
    ap.add_argument("--iface", required=True, help="where the node under test listens")
    ap.add_argument("--to", default="ECU", help="the DBC node to replay to (its own frames are left out)")
    ap.add_argument("--from-iface", help="only frames recorded on this interface")
    ap.add_argument("--dbc", default="dbc/bsg_p0.dbc")
    ap.add_argument("--start-from-stdin", action="store_true")
    a = ap.parse_args(argv)
    db = cantools.database.load_file(a.dbc)
    if a.to not in {n.name for n in db.nodes}:
        print(f"replay: node {a.to!r} is not in {a.dbc} (nodes: {sorted(n.name for n in db.nodes)})", file=sys.stderr)
        return 2
    try:
        frames = select(a.log, db, a.to, a.from_iface)
    except (OSError, ValueError) as e:
        print(f"replay: {a.log}: {e}", file=sys.stderr)
        return 2
    if not frames:
        print(f"replay: no frames for {a.to} in {a.log}" + (f" on {a.from_iface}" if a.from_iface else ""), file=sys.stderr)
        return 2
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
    except (PermissionError, OSError, AttributeError) as e:
        print(f"replay: SCHED_FIFO not available ({e}); replaying at normal priority", file=sys.stderr)
    bus = can.Bus(interface="socketcan", channel=a.iface, receive_own_messages=False, fd=True)
    if a.start_from_stdin:
        print("READY", flush=True)
        start_ns = int(sys.stdin.readline())
    else:
        start_ns = time.monotonic_ns() + 100_000_000
    late = sorted(replay(bus, frames, start_ns))
    bus.shutdown()
    q = lambda p: round(late[min(len(late) - 1, int(p * len(late)))] * 1e-3, 1)  # noqa: E731
    print(json.dumps({"frames": len(frames), "span_s": round(frames[-1][0], 6),
                      "late_p50_us": q(0.5), "late_p99_us": q(0.99), "late_max_us": round(late[-1] * 1e-3, 1)}),
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
