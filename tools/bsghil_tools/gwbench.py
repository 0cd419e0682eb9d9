"""The fault gateway's own cost: forwarding delay and throughput, against a direct path.

    python -m bsghil_tools.gwbench --a vcan0 --b vcan1 [--dbc dbc/bsg_p0.dbc] [--duration-s 2]

In one run, on the same machine:

1. direct: a sender plays the DBC's cyclic schedule (every message at its cycle time, the design
   frame rate) on A; a receiver on A takes each frame's kernel receive timestamp. Delay = that
   timestamp minus the sender's clock just before ``send``.
2. gateway: the same with ``bsghil_tools.gateway`` (no faults) forwarding A to B, the receiver on
   B: what the ECU-to-plant path costs with the gateway in it.
3. throughput: frames paced at 1, 2, 4 and 8 times the design rate for half a second each, on
   the direct path and through the gateway; frames lost at each rate (the receiver is candump
   where it is installed, so a Python receive loop is not what is measured).

Each frame carries a sequence number in its first 4 bytes, so delays pair exactly and losses are
counted, not guessed. Prints a table and, with ``--json``, writes the figures. No threshold is
asserted here; the test suite checks that the gateway loses nothing at the design rate.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time

import can
import cantools


def schedule(db, duration_s):
    """[(t_s, id, dlc)] of the DBC's cyclic messages over ``duration_s``."""
    ev = []
    for m in db.messages:
        if m.cycle_time:
            c = m.cycle_time / 1000
            ev += [(k * c, m.frame_id, max(4, m.length)) for k in range(int(duration_s / c))]
    return sorted(ev)


class Receiver(threading.Thread):
    def __init__(self, channel):
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False)
        self.rx = {}
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            m = self.bus.recv(timeout=0.05)
            if m is not None and len(m.data) >= 4:
                self.rx[int.from_bytes(m.data[:4], "little")] = m.timestamp

    def close(self):
        self.stop.set()
        self.join(timeout=2)
        self.bus.shutdown()


def stop(proc, kill_after_s=None):
    """Ends a helper process: SIGTERM, then, with ``kill_after_s``, SIGKILL if it has not ended by
    then. Only for a helper whose exit reports nothing the benchmark counts (the gateway: the
    receivers count its frames); candump is waited for, as a kill would lose its buffered lines.
    (In tools/vcan-vm a guest-time timeout can expire early while the guest waits on host file
    I/O, see tests/python/conftest.py: a kill there is early, never wrong.)"""
    proc.terminate()
    try:
        proc.wait(timeout=kill_after_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def pct(xs, q):
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def run_path(tx_channel, rx_channel, events, seq0):
    """Sends ``events`` on their schedule; returns (sent, delays_us, lost)."""
    rx = Receiver(rx_channel)
    rx.start()
    tx = can.Bus(interface="socketcan", channel=tx_channel, receive_own_messages=False)
    time.sleep(0.1)
    sent = {}
    t0 = time.monotonic() + 0.05
    for k, (t, ident, dlc) in enumerate(events):
        due = t0 + t
        while (left := due - time.monotonic()) > 0:
            if left > 3e-4:
                time.sleep(left - 2e-4)
        seq = seq0 + k
        data = seq.to_bytes(4, "little") + bytes(dlc - 4)
        sent[seq] = time.time()
        tx.send(can.Message(arbitration_id=ident, is_extended_id=False, data=data))
    time.sleep(0.2)
    rx.close()
    tx.shutdown()
    delays = sorted((rx.rx[s] - t) * 1e6 for s, t in sent.items() if s in rx.rx)
    return len(sent), delays, sum(1 for s in sent if s not in rx.rx)


def blast(tx_channel, rx_channel, n, seq0, rate_hz):
    """``n`` frames paced at ``rate_hz``. Returns (offered frames/s, received frames/s, lost).
    The receiver is candump (C, can-utils) writing to a temporary file where it exists, so
    the measurement is of the path and not of a Python receive loop; else the Python receiver."""
    dump = shutil.which("candump")
    tmpdir = tempfile.mkdtemp(prefix="gwbench-")
    path = os.path.join(tmpdir, "rx.log")
    rx = None
    if dump:
        out = open(path, "w")
        proc = subprocess.Popen([dump, "-L", rx_channel], stdout=out)
    else:
        rx = Receiver(rx_channel)
        rx.start()
    tx = can.Bus(interface="socketcan", channel=tx_channel, receive_own_messages=False)
    time.sleep(0.5)
    t0 = time.time()
    retries = 0
    start = time.monotonic()
    for k in range(n):
        while time.monotonic() < start + k / rate_hz:
            pass
        msg = can.Message(arbitration_id=0x123, is_extended_id=False, data=(seq0 + k).to_bytes(4, "little") + bytes(4))
        while True:  # a full transmit queue (ENOBUFS): wait and send the same frame again
            try:
                tx.send(msg)
                break
            except can.CanError:
                retries += 1
                time.sleep(5e-5)
    offered = n / (time.time() - t0)
    time.sleep(0.5)
    tx.shutdown()
    if dump:
        stop(proc)
        out.close()
        ts = []
        for line in open(path).read().splitlines():
            stamp, _, frame = line.split()
            ident, data = frame.split("#")
            if int(ident, 16) == 0x123 and seq0 <= int.from_bytes(bytes.fromhex(data[:8]), "little") < seq0 + n:
                ts.append(float(stamp[1:-1]))
    else:
        rx.close()
        ts = sorted(rx.rx.values())
    shutil.rmtree(tmpdir, ignore_errors=True)
    rate = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else float("nan")
    return offered, rate, n - len(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bsghil_tools.gwbench", description=__doc__.splitlines()[0])
    ap.add_argument("--a", default="vcan0")
    ap.add_argument("--b", default="vcan1")
    ap.add_argument("--dbc", default="dbc/bsg_p0.dbc")
    ap.add_argument("--duration-s", type=float, default=2.0)
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    # Normal priority on purpose: the paced sender spins, and at SCHED_FIFO it would starve the
    # receiver (candump) and measure the socket buffer instead of the path.
    db = cantools.database.load_file(a.dbc)
    events = schedule(db, a.duration_s)
    rate_hz = len(events) / a.duration_s
    direct = run_path(a.a, a.a, events, 0)
    rates = [m * rate_hz for m in (1, 2, 4, 8)]
    n_of = lambda r: int(r * 0.5)  # noqa: E731  (half a second per rate)
    with tempfile.TemporaryDirectory() as d:
        empty = os.path.join(d, "none.toml")
        open(empty, "w").close()
        gw = subprocess.Popen([sys.executable, "-m", "bsghil_tools.gateway", "--a", a.a, "--b", a.b, "--dbc", a.dbc,
                               "--scenario", empty, "--log", os.path.join(d, "log.jsonl"), "--duration-s", "3600"],
                              stdout=subprocess.PIPE, text=True)
        if gw.stdout.readline().strip() != "READY":
            print("gwbench: the gateway did not start", file=sys.stderr)
            return 1
        via = run_path(a.a, a.b, events, 10_000_000)
        via_steps = [blast(a.a, a.b, n_of(r), 30_000_000 + 1_000_000 * i, r) for i, r in enumerate(rates)]
        stop(gw, kill_after_s=10)
    direct_steps = [blast(a.a, a.a, n_of(r), 20_000_000 + 1_000_000 * i, r) for i, r in enumerate(rates)]
    res = {"design_rate_hz": round(rate_hz, 1), "frames": direct[0],
           "direct": {"p50_us": round(pct(direct[1], 0.5), 1), "p99_us": round(pct(direct[1], 0.99), 1), "lost": direct[2]},
           "gateway": {"p50_us": round(pct(via[1], 0.5), 1), "p99_us": round(pct(via[1], 0.99), 1), "lost": via[2]},
           "throughput": [{"offered_fps": round(r), "frames": n_of(r),
                           "direct_lost": d[2], "gateway_lost": g[2]}
                          for r, d, g in zip(rates, direct_steps, via_steps)]}
    res["added_p50_us"] = round(res["gateway"]["p50_us"] - res["direct"]["p50_us"], 1)
    res["added_p99_us"] = round(res["gateway"]["p99_us"] - res["direct"]["p99_us"], 1)
    print(f"gateway benchmark: {res['frames']} frames at the design rate ({rate_hz:.0f} frames/s)")
    print(f"{'path':<10} {'p50 us':>9} {'p99 us':>9} {'lost':>6}")
    for k in ("direct", "gateway"):
        print(f"{k:<10} {res[k]['p50_us']:>9} {res[k]['p99_us']:>9} {res[k]['lost']:>6}")
    print("throughput (0.5 s per rate; the receiver is candump where installed):")
    print(f"{'offered frames/s':>17} {'frames':>7} {'direct lost':>12} {'gateway lost':>13}")
    for t in res["throughput"]:
        print(f"{t['offered_fps']:>17} {t['frames']:>7} {t['direct_lost']:>12} {t['gateway_lost']:>13}")
    print(f"added by the gateway: p50 {res['added_p50_us']} us, p99 {res['added_p99_us']} us")
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
