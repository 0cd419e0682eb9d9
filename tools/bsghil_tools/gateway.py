"""Man-in-the-middle fault gateway between two CAN interfaces (ECU on A, plant on B).

    python -m bsghil_tools.gateway --a vcan0 --b vcan1 --dbc dbc/bsg_p0.dbc \\
        --scenario tests/faults/burst-drop-speed.toml --log out/faults.jsonl [--duration-s 5]

Every frame is forwarded to the other side, except as the scenario's faults say. Time is
measured from the first frame the gateway sees (the bench's first cycle). Every fault applied
is logged as one JSON line: ``{"t": s, "fault": index, "kind": ..., "message": ..., "id": ...}``.
The gateway prints ``READY`` on stdout once both interfaces are open.

Scenario file (TOML), a list of ``[[fault]]`` tables:

| key | meaning |
|---|---|
| ``kind`` | ``drop``, ``delay``, ``duplicate``, ``corrupt`` (flip ``bits``), ``bad_crc``, ``counter_freeze``, ``counter_jump`` (by ``jump``), ``override`` (``signal`` = ``value``, E2E kept valid), ``stuck`` (``signal`` frozen at its first value, E2E valid), ``dlc`` (to ``dlc`` bytes), ``blackout`` (everything in ``direction``), ``inject`` (send ``message`` with ``signals``; ``e2e`` = ``valid`` / ``bad_crc`` / ``wrong_counter``) |
| ``message`` | DBC message name (not for ``blackout``) |
| ``direction`` | ``a_to_b`` or ``b_to_a``; default: both (``inject``: ``to_b`` or ``to_a``) |
| ``at_s`` | start, seconds after the first frame |
| ``duration_s`` / ``count`` | how long / how many frames (default: one frame) |
| ``probability``, ``seed`` | apply to each matching frame with this probability (default 1) |
| ``delay_s`` | for ``delay`` |
| ``every_s`` | for ``inject``: repeat period (with ``count``) |
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import sys
import threading
import time
import tomllib

import can
import cantools

from . import e2e

KINDS = {
    "drop", "delay", "duplicate", "corrupt", "bad_crc", "counter_freeze", "counter_jump",
    "override", "stuck", "dlc", "blackout", "inject",
}


class ScenarioError(ValueError):
    pass


def load_scenario(path, db):
    with open(path, "rb") as f:
        data = tomllib.load(f)
    faults = data.get("fault", [])
    for i, f in enumerate(faults):
        k = f.get("kind")
        if k not in KINDS:
            raise ScenarioError(f"{path}: fault {i}: kind {k!r} is not one of {sorted(KINDS)}")
        if k != "blackout":
            try:
                db.get_message_by_name(f["message"])
            except (KeyError, TypeError):
                raise ScenarioError(f"{path}: fault {i}: message {f.get('message')!r} not in the DBC")
        if "at_s" not in f:
            raise ScenarioError(f"{path}: fault {i}: at_s missing")
    return faults


class Gateway:
    """Forwards frames between two buses and applies faults. The hot path (a frame no fault
    targets) does a dictionary lookup and a send; DBC work is done once, at start-up."""

    def __init__(self, a, b, db, faults, log):
        self.bus = {"a": can.Bus(interface="socketcan", channel=a, receive_own_messages=False),
                    "b": can.Bus(interface="socketcan", channel=b, receive_own_messages=False)}
        self.db = db
        self.faults = faults
        self.log = log
        self.lock = threading.Lock()
        self.t0 = None
        self.applied = [0] * len(faults)
        self.rng = [random.Random(f.get("seed", i)) for i, f in enumerate(faults)]
        self.state = [dict() for _ in faults]
        self.pending = []  # (due monotonic, seq, side, msg)
        self.seq = 0
        self.stop = threading.Event()
        self.counters = {}  # last counter seen per (direction, message), for injected frames
        self.forwarded = {"a_to_b": 0, "b_to_a": 0}
        self.events = []  # faults applied, written to the log at the end (no I/O per frame)
        self.by_id = {m.frame_id: m for m in db.messages}
        self.specs = {m.name: e2e.e2e_spec(m, db) for m in db.messages}
        self.targeted = {f["message"] for f in faults if f["kind"] not in ("blackout", "inject")}
        self.counted = {f["message"] for f in faults if f["kind"] == "inject"}
        self.blackout = any(f["kind"] == "blackout" for f in faults)

    def now(self):
        return time.monotonic() - (self.t0 or time.monotonic())

    def record(self, i, kind, msg_name, ident, **detail):
        with self.lock:
            self.applied[i] += 1
            self.events.append({"t": round(self.now(), 6), "fault": i, "kind": kind, "message": msg_name, "id": ident, **detail})

    def write_log(self):
        for ev in self.events:
            self.log.write(json.dumps(ev) + "\n")
        self.log.flush()

    def active(self, i, f, t):
        if t < f["at_s"]:
            return False
        if "duration_s" in f:
            return t < f["at_s"] + f["duration_s"]
        return self.applied[i] < f.get("count", 1)

    def message_of(self, frame):
        return self.by_id.get(frame.arbitration_id)

    def reprotect(self, m, data, counter=None):
        spec = self.specs[m.name]
        if spec is None:
            return data
        if counter is not None:
            sig = m.get_signal_by_name(spec.counter_signal)
            byte, shift = sig.start // 8, sig.start % 8
            data[byte] = (data[byte] & ~(0x0F << shift) & 0xFF) | ((counter & 0x0F) << shift)
        data[spec.crc_byte] = e2e.frame_crc(spec, bytes(data))
        return data

    def counter_of(self, m, data):
        spec = self.specs[m.name]
        if spec is None:
            return None
        sig = m.get_signal_by_name(spec.counter_signal)
        return (data[sig.start // 8] >> (sig.start % 8)) & 0x0F

    def transform(self, direction, frame):
        """Returns [(delay_s, frame)] to send (empty: dropped)."""
        t = self.now()
        m = self.message_of(frame)
        out = [(0.0, frame)]
        for i, f in enumerate(self.faults):
            if f["kind"] == "inject":
                continue
            if f.get("direction", direction) != direction:
                continue
            if f["kind"] != "blackout" and (m is None or m.name != f["message"]):
                continue
            if not self.active(i, f, t):
                continue
            if self.rng[i].random() >= f.get("probability", 1.0):
                continue
            k = f["kind"]
            name = m.name if m else None
            data = bytearray(frame.data)
            if k in ("drop", "blackout"):
                self.record(i, k, name, frame.arbitration_id)
                return []
            if k == "delay":
                self.record(i, k, name, frame.arbitration_id, delay_s=f["delay_s"])
                out = [(d + f["delay_s"], fr) for d, fr in out]
                continue
            if k == "duplicate":
                self.record(i, k, name, frame.arbitration_id)
                out = out + out
                continue
            if k == "corrupt":
                for b in f.get("bits", [17]):
                    data[b // 8] ^= 1 << (b % 8)
                self.record(i, k, name, frame.arbitration_id, bits=f.get("bits", [17]))
            elif k == "bad_crc":
                spec = self.specs[m.name]
                data[spec.crc_byte] ^= 0xFF
                self.record(i, k, name, frame.arbitration_id)
            elif k == "counter_freeze":
                st = self.state[i]
                c = st.setdefault("counter", self.counter_of(m, data))
                data = self.reprotect(m, data, c)
                self.record(i, k, name, frame.arbitration_id, counter=c)
            elif k == "counter_jump":
                c = (self.counter_of(m, data) + f.get("jump", 5)) & 0x0F
                data = self.reprotect(m, data, c)
                self.record(i, k, name, frame.arbitration_id, counter=c)
            elif k in ("override", "stuck"):
                values = m.decode(bytes(data), decode_choices=False, scaling=True)
                st = self.state[i]
                v = f["value"] if k == "override" else st.setdefault("value", values[f["signal"]])
                values[f["signal"]] = v
                counter = self.counter_of(m, data)
                data = bytearray(m.encode(values, scaling=True, strict=False))
                data = self.reprotect(m, data, counter)
                self.record(i, k, name, frame.arbitration_id, signal=f["signal"], value=v)
            elif k == "dlc":
                n = f["dlc"]
                data = (data + bytearray(8))[:n]
                self.record(i, k, name, frame.arbitration_id, dlc=n)
            frame = can.Message(arbitration_id=frame.arbitration_id, is_extended_id=frame.is_extended_id, data=bytes(data))
            out = [(d, frame) for d, _ in out]
        return out

    def forward(self, src, dst, direction):
        bus = self.bus[src]
        while not self.stop.is_set():
            frame = bus.recv(timeout=0.05)
            if frame is None or frame.is_error_frame or frame.is_remote_frame:
                continue
            if self.t0 is None:
                with self.lock:
                    if self.t0 is None:
                        self.t0 = time.monotonic()
            m = self.by_id.get(frame.arbitration_id)
            if m is not None and m.name in self.counted:
                c = self.counter_of(m, bytearray(frame.data))
                if c is not None:
                    self.counters[(direction, m.name)] = c
            if not self.blackout and (m is None or m.name not in self.targeted):
                self.send(dst, frame)  # the hot path: nothing to do with this frame
                self.forwarded[direction] += 1
                continue
            for delay, fr in self.transform(direction, frame):
                if delay <= 0:
                    self.send(dst, fr)
                else:
                    with self.lock:
                        self.seq += 1
                        heapq.heappush(self.pending, (time.monotonic() + delay, self.seq, dst, fr))
            self.forwarded[direction] += 1

    def send(self, side, frame):
        try:
            self.bus[side].send(frame)
        except can.CanError as e:
            print(f"gateway: send on {side} failed: {e}", file=sys.stderr)

    def delayed(self):
        while not self.stop.is_set():
            due = None
            with self.lock:
                if self.pending and self.pending[0][0] <= time.monotonic():
                    _, _, side, fr = heapq.heappop(self.pending)
                    due = (side, fr)
            if due:
                self.send(*due)
            else:
                time.sleep(0.0002)

    def injector(self):
        jobs = sorted((f["at_s"], i) for i, f in enumerate(self.faults) if f["kind"] == "inject")
        for at, i in jobs:
            f = self.faults[i]
            m = self.db.get_message_by_name(f["message"])
            for n in range(f.get("count", 1)):
                when = at + n * f.get("every_s", 0.001)
                while not self.stop.is_set() and (self.t0 is None or self.now() < when):
                    time.sleep(0.0002)
                if self.stop.is_set():
                    return
                values = {s.name: 0 for s in m.signals}
                values.update(f.get("signals", {}))
                data = bytearray(m.encode(values, scaling=True, strict=False))
                side = "b" if f.get("direction", "to_b") == "to_b" else "a"
                direction = "a_to_b" if side == "b" else "b_to_a"
                last = self.counters.get((direction, m.name), 0)
                mode = f.get("e2e", "valid")
                if self.specs[m.name] is not None:
                    counter = (last + 1) & 0x0F if mode != "wrong_counter" else (last + 7) & 0x0F
                    data = self.reprotect(m, data, counter)
                    if mode == "bad_crc":
                        data[self.specs[m.name].crc_byte] ^= 0x5A
                self.send(side, can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=bytes(data)))
                self.record(i, "inject", m.name, m.frame_id, e2e=mode)

    def run(self, duration_s):
        # Forwarding is a real-time job too: short GIL slices, and SCHED_FIFO where permitted.
        sys.setswitchinterval(0.0002)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
        except (PermissionError, OSError, AttributeError) as e:
            print(f"gateway: SCHED_FIFO not available ({e}); forwarding at normal priority", file=sys.stderr)
        threads = [threading.Thread(target=self.forward, args=("a", "b", "a_to_b"), daemon=True),
                   threading.Thread(target=self.forward, args=("b", "a", "b_to_a"), daemon=True),
                   threading.Thread(target=self.delayed, daemon=True),
                   threading.Thread(target=self.injector, daemon=True)]
        for th in threads:
            th.start()
        print("READY", flush=True)
        deadline = time.monotonic() + duration_s
        try:
            while time.monotonic() < deadline:
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        self.stop.set()
        for th in threads:
            th.join(timeout=1)
        for b in self.bus.values():
            b.shutdown()
        self.write_log()


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bsghil_tools.gateway", description=__doc__.splitlines()[0])
    ap.add_argument("--a", default="vcan0", help="the ECU's interface")
    ap.add_argument("--b", default="vcan1", help="the plant's interface")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--log", required=True, help="JSON lines, one per fault applied")
    ap.add_argument("--duration-s", type=float, default=10.0)
    a = ap.parse_args(argv)
    db = cantools.database.load_file(a.dbc)
    try:
        faults = load_scenario(a.scenario, db)
    except ScenarioError as e:
        print(f"gateway: {e}", file=sys.stderr)
        return 2
    with open(a.log, "w") as log:
        gw = Gateway(a.a, a.b, db, faults, log)
        gw.run(a.duration_s)
        summary = {"applied": gw.applied, "forwarded": gw.forwarded}
        print(json.dumps(summary), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
