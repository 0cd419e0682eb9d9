"""Man-in-the-middle fault gateway between two CAN interfaces (ECU on A, plant on B).

    python -m bsghil_tools.gateway --a vcan0 --b vcan1 --dbc dbc/bsg_p0.dbc \\
        --scenario tests/faults/burst-drop-speed.toml --log out/faults.jsonl [--duration-s 5]

Every frame is forwarded to the other side, except as the scenario's faults say. Time is
measured from the first frame the gateway sees (the bench's first cycle). Every fault applied
is logged as one JSON line: ``{"t": s, "fault": index, "kind": ..., "message": ..., "id": ...}``.
The gateway prints ``READY`` on stdout once both interfaces are open.

Scenario file (TOML): an optional ``[bus]`` table and a list of ``[[fault]]`` tables.

``[bus]`` makes the gateway emulate the physical bus between the two sides (a vcan has no bit
rate; see :mod:`bsghil_tools.wire`): ``bitrate`` (bit/s, e.g. 500000), ``tx_queue_len`` (frames
per sending node, default 10 as Linux's CAN ``txqueuelen``). Every frame, in both directions and
from the injectors, then takes its worst-case bit time on one shared wire and waits for
arbitration (lowest ID first); a frame refused by a full node queue is lost and logged as
``queue_full``. Without ``[bus]`` frames are forwarded at once.

| key | meaning |
|---|---|
| ``kind`` | ``drop``, ``delay``, ``duplicate``, ``corrupt`` (flip ``bits``), ``bad_crc``, ``counter_freeze``, ``counter_jump`` (by ``jump``), ``override`` (``signal`` = ``value``, E2E kept valid), ``stuck`` (``signal`` frozen at its first value, E2E valid), ``dlc`` (to ``dlc`` bytes), ``blackout`` (everything in ``direction``), ``inject`` (send ``message`` with ``signals``; ``e2e`` = ``valid`` / ``bad_crc`` / ``wrong_counter``), ``flood`` (frames of ``id``, ``dlc`` bytes at ``load`` of the bus, needs ``[bus]``; on the wire only, or also sent to ``direction``), ``random`` (like cangen: ``rate_hz`` frames of random ID, DLC and data; ``ids`` = ``unused`` (not in the DBC, default) or ``any``) |
| ``message`` | DBC message name (not for ``blackout``, ``flood``, ``random``) |
| ``direction`` | ``a_to_b`` or ``b_to_a``; default: both (``inject``: ``to_b`` or ``to_a``) |
| ``at_s`` | start, seconds after the first frame |
| ``duration_s`` / ``count`` | how long / how many frames (default: one frame) |
| ``probability``, ``seed`` | apply to each matching frame with this probability (default 1) |
| ``delay_s`` | for ``delay`` |
| ``every_s`` | for ``inject``: repeat period (with ``count``) |
| ``id``, ``dlc``, ``load`` | for ``flood``: identifier (default 0x000, the highest priority), data bytes (default 8), fraction of the bit rate in (0, 1] |
| ``rate_hz``, ``ids`` | for ``random`` |

Injected and random frames go to ``direction`` = ``to_a`` (the ECU's side) or ``to_b`` (the
plant's, default); a flood's frames only with ``direction`` (else they exist on the emulated wire
alone, which is what delays the bench's frames; sending thousands per second costs CPU).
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
from .wire import Flood, Wire

KINDS = {
    "drop", "delay", "duplicate", "corrupt", "bad_crc", "counter_freeze", "counter_jump",
    "override", "stuck", "dlc", "blackout", "inject", "flood", "random",
}
BUS_LEVEL = {"blackout", "inject", "flood", "random"}  # not tied to one forwarded message
NO_MESSAGE = {"blackout", "flood", "random"}


class ScenarioError(ValueError):
    pass


def load_scenario(path, db):
    """Returns (faults, bus) where bus is the ``[bus]`` table or None."""
    with open(path, "rb") as f:
        try:
            data = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ScenarioError(f"{path}: {e}") from None
    unknown = set(data) - {"fault", "bus"}
    if unknown:
        raise ScenarioError(f"{path}: unknown table(s) {sorted(unknown)}; expected [bus] and [[fault]]")
    bus = data.get("bus")
    if bus is not None:
        if not isinstance(bus.get("bitrate"), (int, float)) or bus["bitrate"] <= 0:
            raise ScenarioError(f"{path}: [bus] bitrate must be a positive number of bit/s")
        if set(bus) - {"bitrate", "tx_queue_len"}:
            raise ScenarioError(f"{path}: [bus] knows bitrate and tx_queue_len, not {sorted(set(bus) - {'bitrate', 'tx_queue_len'})}")
    faults = data.get("fault", [])
    for i, f in enumerate(faults):
        k = f.get("kind")
        if k not in KINDS:
            raise ScenarioError(f"{path}: fault {i}: kind {k!r} is not one of {sorted(KINDS)}")
        if k not in NO_MESSAGE:
            try:
                db.get_message_by_name(f["message"])
            except (KeyError, TypeError):
                raise ScenarioError(f"{path}: fault {i}: message {f.get('message')!r} not in the DBC")
        if "at_s" not in f:
            raise ScenarioError(f"{path}: fault {i}: at_s missing")
        if k == "flood":
            if bus is None:
                raise ScenarioError(f"{path}: fault {i}: a flood needs [bus] bitrate (a vcan has no bus load of its own)")
            if not 0 < f.get("load", 0) <= 1 or "duration_s" not in f:
                raise ScenarioError(f"{path}: fault {i}: flood needs load in (0, 1] and duration_s")
        if k == "random":
            if f.get("rate_hz", 0) <= 0 or ("duration_s" not in f and "count" not in f):
                raise ScenarioError(f"{path}: fault {i}: random needs rate_hz > 0 and duration_s or count")
            if f.get("ids", "unused") not in ("unused", "any"):
                raise ScenarioError(f"{path}: fault {i}: ids must be 'unused' or 'any'")
        if k in ("inject", "flood", "random") and f.get("direction", "to_b") not in ("to_a", "to_b"):
            raise ScenarioError(f"{path}: fault {i}: direction must be to_a or to_b for {k}")
    return faults, bus


class Gateway:
    """Forwards frames between two buses and applies faults. The hot path (a frame no fault
    targets) does a dictionary lookup and a send; DBC work is done once, at start-up."""

    def __init__(self, a, b, db, faults, log, bus_cfg=None):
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
        self.targeted = {f["message"] for f in faults if f["kind"] not in BUS_LEVEL}
        self.counted = {f["message"] for f in faults if f["kind"] == "inject"}
        self.blackout = any(f["kind"] == "blackout" for f in faults)
        self.wire = None
        self.deliveries = []  # (end of frame on the wire, seq, side, msg)
        self.floods = []  # (fault index, Flood)
        if bus_cfg is not None:
            self.wire = Wire(bus_cfg["bitrate"], bus_cfg.get("tx_queue_len", 10))
        self.inject_base = {}
        for i, f in enumerate(faults):
            if f["kind"] == "inject":
                self.inject_frame(i, f, db.get_message_by_name(f["message"]))
        unused = sorted(set(range(0x800)) - {m.frame_id for m in db.messages if not m.is_extended_frame})
        self.random_ids = {"unused": unused, "any": list(range(0x800))}

    def now(self):
        return time.monotonic() - (self.t0 or time.monotonic())

    def record(self, i, kind, msg_name, ident, **detail):
        with self.lock:
            if i is not None:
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
            if f["kind"] in BUS_LEVEL and f["kind"] != "blackout":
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
                # The hot path: nothing to do with this frame.
                self.forwarded[direction] += int(self.emit(dst, frame, direction))
                continue
            for delay, fr in self.transform(direction, frame):
                if delay <= 0:
                    self.emit(dst, fr, direction)
                else:
                    with self.lock:
                        self.seq += 1
                        heapq.heappush(self.pending, (time.monotonic() + delay, self.seq, dst, fr, direction))
            self.forwarded[direction] += 1

    def emit(self, side, frame, node):
        """Sends ``frame`` to ``side`` now, or, with the bus emulated, queues it at ``node`` for
        the wire. False: the node's queue refused it (logged)."""
        if self.wire is None:
            self.send(side, frame)
            return True
        with self.lock:
            ok = self.wire.offer(time.monotonic(), node, frame.arbitration_id, len(frame.data),
                                 frame.is_extended_id, (side, frame))
        if not ok:
            m = self.by_id.get(frame.arbitration_id)
            self.record(None, "queue_full", m.name if m else None, frame.arbitration_id, node=node)
        return ok

    def send(self, side, frame):
        try:
            self.bus[side].send(frame)
        except can.CanError as e:
            print(f"gateway: send on {side} failed: {e}", file=sys.stderr)

    def delayed(self):
        """Frames a fault delays (the sending node is late), and with the bus emulated the wire:
        arbitration up to now, and delivery of each frame when its last bit is on the wire."""
        while not self.stop.is_set():
            now = time.monotonic()
            due = []
            with self.lock:
                while self.pending and self.pending[0][0] <= now:
                    _, _, side, fr, node = heapq.heappop(self.pending)
                    if self.wire is None:
                        due.append((side, fr))
                    elif not self.wire.offer(now, node, fr.arbitration_id, len(fr.data), fr.is_extended_id, (side, fr)):
                        self.events.append({"t": round(self.now(), 6), "fault": None, "kind": "queue_full", "id": fr.arbitration_id, "node": node})
                if self.wire is not None:
                    for t_end, payload in self.wire.advance(now):
                        self.seq += 1
                        heapq.heappush(self.deliveries, (t_end, self.seq) + tuple(payload))
                    while self.deliveries and self.deliveries[0][0] <= now:
                        _, _, side, fr = heapq.heappop(self.deliveries)
                        due.append((side, fr))
            for side, fr in due:
                self.send(side, fr)
            if not due:
                time.sleep(0.0001)

    def random_frame(self, rng, f):
        ident = rng.choice(self.random_ids[f.get("ids", "unused")])
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 8)))
        return can.Message(arbitration_id=ident, is_extended_id=False, data=data)

    def inject_frame(self, i, f, m):
        # The signal values are fixed: encode them once (cantools is slow, and the GIL it holds
        # would stall the forwarding threads); only counter and CRC are set at send time.
        base = self.inject_base.get(i)
        if base is None:
            values = {s.name: 0 for s in m.signals}
            values.update(f.get("signals", {}))
            base = self.inject_base[i] = bytes(m.encode(values, scaling=True, strict=False))
        data = bytearray(base)
        direction = "a_to_b" if f.get("direction", "to_b") == "to_b" else "b_to_a"
        last = self.counters.get((direction, m.name), 0)
        mode = f.get("e2e", "valid")
        if self.specs[m.name] is not None:
            counter = (last + 1) & 0x0F if mode != "wrong_counter" else (last + 7) & 0x0F
            data = self.reprotect(m, data, counter)
            if mode == "bad_crc":
                data[self.specs[m.name].crc_byte] ^= 0x5A
        return can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=bytes(data)), mode

    def injector(self):
        """Bus-level injectors, in time order: injected messages, random frames, floods."""
        jobs = []  # (time after t0, fault index, n)
        for i, f in enumerate(self.faults):
            if f["kind"] in ("inject", "random"):
                jobs.append((f["at_s"], i, 0))
            elif f["kind"] == "flood":
                jobs.append((f["at_s"], i, 0))
                jobs.append((f["at_s"] + f["duration_s"], i, -1))
        heapq.heapify(jobs)
        while jobs and not self.stop.is_set():
            when, i, n = heapq.heappop(jobs)
            while not self.stop.is_set() and (self.t0 is None or self.now() < when):
                time.sleep(0.0002)
            if self.stop.is_set():
                return
            f = self.faults[i]
            side = "b" if f.get("direction", "to_b") == "to_b" else "a"
            if f["kind"] == "inject":
                m = self.db.get_message_by_name(f["message"])
                frame, mode = self.inject_frame(i, f, m)
                self.emit(side, frame, f"tester{i}")
                self.record(i, "inject", m.name, m.frame_id, e2e=mode)
                if n + 1 < f.get("count", 1):
                    heapq.heappush(jobs, (when + f.get("every_s", 0.001), i, n + 1))
            elif f["kind"] == "random":
                frame = self.random_frame(self.rng[i], f)
                self.emit(side, frame, f"random{i}")
                m = self.by_id.get(frame.arbitration_id)
                self.record(i, "random", m.name if m else None, frame.arbitration_id, dlc=len(frame.data), data=frame.data.hex())
                nxt = when + 1.0 / f["rate_hz"]
                more = nxt < f["at_s"] + f["duration_s"] if "duration_s" in f else n + 1 < f["count"]
                if more:
                    heapq.heappush(jobs, (nxt, i, n + 1))
            elif n == 0:  # flood start
                self.start_flood(i, f, side)
            else:  # flood end
                self.end_flood(i, f)

    def start_flood(self, i, f, side):
        if "direction" in f:
            # The frames are sent too: a sender thread at the flood's rate (not on the wire).
            threading.Thread(target=self.flood_sender, args=(i, f, side), daemon=True).start()
        if self.wire is None:
            return
        t = time.monotonic()
        fl = Flood(can_id=f.get("id", 0), dlc=f.get("dlc", 8), load=f["load"], start_s=t, end_s=t + f["duration_s"])
        with self.lock:
            self.wire.add_flood(fl)
        self.floods.append((i, fl))
        self.record(i, "flood", None, fl.can_id, phase="start", load=f["load"], bitrate=self.wire.bitrate)

    def end_flood(self, i, f):
        for j, fl in self.floods:
            if j == i:
                busy = fl.sent * fl.bits / self.wire.bitrate
                self.record(i, "flood", None, fl.can_id, phase="end", frames=fl.sent,
                            load_measured=round(busy / f["duration_s"], 4))

    def flood_sender(self, i, f, side):
        from .wire import frame_bits
        period = frame_bits(f.get("dlc", 8)) / (self.wire.bitrate * f["load"]) if self.wire else 0.001
        frame = can.Message(arbitration_id=f.get("id", 0), is_extended_id=False, data=bytes(f.get("dlc", 8)))
        t0 = time.monotonic()
        k = 0
        while not self.stop.is_set() and time.monotonic() < t0 + f["duration_s"]:
            if time.monotonic() >= t0 + k * period:
                self.send(side, frame)
                k += 1
            else:
                time.sleep(0.00005)
        self.record(i, "flood_sent", None, frame.arbitration_id, frames=k, side=side)

    def wire_summary(self):
        if self.wire is None:
            return None
        st = self.wire.stats
        waits = sorted(st.waits_s)

        def pct(q):
            return round(waits[min(len(waits) - 1, int(q * len(waits)))] * 1e3, 3) if waits else None

        return {"bitrate": self.wire.bitrate, "frames": st.frames, "refused": st.refused,
                "flood_busy_s": round(st.flood_busy_s, 6), "wait_p50_ms": pct(0.5),
                "wait_p99_ms": pct(0.99), "wait_max_ms": round(st.max_wait_s * 1e3, 3)}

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
    ap.add_argument("--summary", help="write the run's summary (faults applied, frames forwarded, wire statistics) here as JSON")
    a = ap.parse_args(argv)
    db = cantools.database.load_file(a.dbc)
    try:
        faults, bus_cfg = load_scenario(a.scenario, db)
    except ScenarioError as e:
        print(f"gateway: {e}", file=sys.stderr)
        return 2
    with open(a.log, "w") as log:
        gw = Gateway(a.a, a.b, db, faults, log, bus_cfg)
        gw.run(a.duration_s)
        summary = {"applied": gw.applied, "forwarded": gw.forwarded, "wire": gw.wire_summary()}
        print(json.dumps(summary), file=sys.stderr)
        if a.summary:
            with open(a.summary, "w") as f:
                json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
