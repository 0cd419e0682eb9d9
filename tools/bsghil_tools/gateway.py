"""Man-in-the-middle fault gateway between two CAN interfaces (ECU on A, plant on B).

    python -m bsghil_tools.gateway --a vcan0 --b vcan1 --dbc dbc/bsg_p0.dbc \\
        --scenario tests/faults/burst-drop-speed.toml --log out/faults.jsonl [--duration-s 5]

Every frame is forwarded to the other side, except as the scenario's faults say. Time is
measured from the first frame the gateway sees (the bench's first cycle). Every fault applied
is logged as one JSON line: ``{"t": s, "fault": index, "kind": ..., "message": ..., "id": ...}``.
The gateway prints ``READY`` on stdout once both interfaces are open.

E2E: with ``--dbc``, as the DBC's attributes declare it (``E2EDataID``, ``E2ESignalType``: the
bench's CRC-8 SAE J1850). With ``--config SCENARIO.toml`` (a bsg-hil scenario, e.g. a vendor's)
instead, the DBC files and each message's ``[bus.e2e]`` scheme are taken from it, as
``bsg-hil config`` resolves them; every scheme is written, on a counter of any width and byte
order.

Scenario file (TOML): an optional ``[bus]`` table and a list of ``[[fault]]`` tables.

``[bus]`` makes the gateway emulate the physical bus between the two sides (a vcan has no bit
rate; see :mod:`bsghil_tools.wire`): ``bitrate`` (bit/s, e.g. 500000), ``tx_queue_len`` (frames
per sending node, default 10 as Linux's CAN ``txqueuelen``). Every frame, in both directions and
from the injectors, then takes its worst-case bit time on one shared wire and waits for
arbitration (lowest ID first); a frame refused by a full node queue is lost and logged as
``queue_full``. Without ``[bus]`` frames are forwarded at once.

| key | meaning |
|---|---|
| ``kind`` | ``drop``, ``delay``, ``duplicate``, ``corrupt``, ``bad_crc``, ``counter_freeze``, ``counter_jump`` (by ``jump``), ``override`` (``signal`` = ``value``, E2E kept valid), ``stuck`` (``signal`` frozen at its first value, E2E valid), ``dlc`` (to ``dlc`` bytes), ``reorder`` (hold a frame back and send it after the next one of its message), ``blackout`` (everything in ``direction``), ``inject`` (send ``message`` with ``signals``; ``e2e`` = ``valid`` / ``bad_crc`` / ``wrong_counter``), ``replay`` (capture the first frame of ``message`` sent towards ``direction`` at or after ``at_s`` and resend it ``replay_after_s`` later, ``count`` times ``every_s`` apart: the replay attack), ``flood`` (frames of ``id``, ``dlc`` bytes at ``load`` of the bus, needs ``[bus]``; on the wire only, or also sent to ``direction``), ``random`` (like cangen: ``rate_hz`` frames of random ID, DLC and data; ``ids`` = ``unused`` (not in the DBC, default) or ``any``) |
| ``message`` | DBC message name (not for ``blackout``, ``flood``, ``random``) |
| ``direction`` | ``a_to_b`` or ``b_to_a``; default: both (``inject``, ``replay``, ``flood``, ``random``: ``to_b`` or ``to_a``) |
| ``at_s`` | start, seconds after the first frame (required) |
| ``duration_s`` / ``count`` | how long / how many frames (default: one frame; not both) |
| ``probability``, ``seed`` | apply to each matching frame with this probability (default 1; not for ``inject``, ``replay``, ``flood``, ``random``); the seed of the fault's random draws |
| ``bits`` | for ``corrupt``: a list of bit positions to flip (``[0, 17]``, each below 8 × the message's length), or a number of random bits flipped per frame, drawn from ``seed`` (default ``[17]``) |
| ``delay_s`` | for ``delay`` (0 < d ≤ 10) |
| ``every_s`` | for ``inject``, ``replay``: repeat period (with ``count``) |
| ``id``, ``dlc``, ``load`` | for ``flood``: identifier (default 0x000, the highest priority), data bytes (default 8), fraction of the bit rate in (0, 1] |
| ``rate_hz``, ``ids`` | for ``random`` |

Every key is checked at load: a key a kind does not take, a wrong type, a value out of range, a
message or signal the DBC does not have is an error naming the file, the fault and the key, and
the gateway exits 2 before it opens a bus. While running, an exception in any of its threads
stops the gateway: it writes the faults applied so far, prints the traceback and exits 1 (a fault
tool that dies silently would leave a "passed" run behind).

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
import shutil
import subprocess
import sys
import threading
import time
import tomllib

import can
import cantools

from . import e2e
from .wire import Flood, Wire

# Keys every fault may have, then each kind's own: key -> (check, what it must be). A key not
# listed for its kind is an error, as is a wrong type; the file, the fault and the key are named.
def _num(lo=None, hi=None, lo_open=False, integer=False):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
            return False
        if v != v or v in (float("inf"), float("-inf")):
            return False
        if lo is not None and (v <= lo if lo_open else v < lo):
            return False
        return hi is None or v <= hi
    # No upper bound: inf itself is no value (refused as not finite), so the interval is open.
    rng = ("(" if lo_open else "[") + f"{lo if lo is not None else '-inf'}, " + (f"{hi}]" if hi is not None else "inf)")
    return check, ("an integer" if integer else "a number") + f" in {rng}"


def _one_of(*opts):
    return (lambda v: v in opts), "one of " + ", ".join(repr(o) for o in opts)


_STR = (lambda v: isinstance(v, str)), "a string"
COMMON = {
    "kind": _STR,
    "at_s": _num(0),
    "duration_s": _num(0, lo_open=True),
    "count": _num(1, integer=True),
    "probability": _num(0, 1, lo_open=True),
    "seed": _num(integer=True),
}
FORWARD_DIRECTION = _one_of("a_to_b", "b_to_a")
SEND_DIRECTION = _one_of("to_a", "to_b")
MSG = {"message": _STR}
KIND_KEYS = {
    "drop": {**MSG, "direction": FORWARD_DIRECTION},
    "delay": {**MSG, "direction": FORWARD_DIRECTION, "delay_s": _num(0, 10, lo_open=True)},
    "duplicate": {**MSG, "direction": FORWARD_DIRECTION},
    "corrupt": {**MSG, "direction": FORWARD_DIRECTION, "bits": (lambda v: True, "")},
    "bad_crc": {**MSG, "direction": FORWARD_DIRECTION},
    "counter_freeze": {**MSG, "direction": FORWARD_DIRECTION},
    "counter_jump": {**MSG, "direction": FORWARD_DIRECTION, "jump": _num(1, 15, integer=True)},
    "override": {**MSG, "direction": FORWARD_DIRECTION, "signal": _STR, "value": _num()},
    "stuck": {**MSG, "direction": FORWARD_DIRECTION, "signal": _STR},
    "dlc": {**MSG, "direction": FORWARD_DIRECTION, "dlc": _num(0, 8, integer=True)},
    "reorder": {**MSG, "direction": FORWARD_DIRECTION},
    "blackout": {"direction": FORWARD_DIRECTION},
    "inject": {**MSG, "direction": SEND_DIRECTION, "signals": (lambda v: isinstance(v, dict), "a table of signal = value"),
               "e2e": _one_of("valid", "bad_crc", "wrong_counter"), "every_s": _num(0, 10, lo_open=True)},
    "replay": {**MSG, "direction": SEND_DIRECTION, "replay_after_s": _num(0, 3600, lo_open=True),
               "every_s": _num(0, 10, lo_open=True)},
    "flood": {"direction": SEND_DIRECTION, "id": _num(0, 0x7FF, integer=True), "dlc": _num(0, 8, integer=True),
              "load": _num(0, 1, lo_open=True)},
    "random": {"direction": SEND_DIRECTION, "rate_hz": _num(0, 100_000, lo_open=True), "ids": _one_of("unused", "any")},
}
REQUIRED = {
    "delay": ("delay_s",), "override": ("signal", "value"), "stuck": ("signal",), "dlc": ("dlc",),
    "flood": ("load", "duration_s"), "random": ("rate_hz",),
}
# Common keys a kind has no use for (an injector repeats by count and every_s, always).
NOT_FOR = {"inject": ("duration_s", "probability"), "replay": ("duration_s", "probability"),
           # Sources on the wire, not frames to pick from (a flood lasts its duration_s).
           "flood": ("count", "probability"), "random": ("probability",)}
# Kinds that work on the message's E2E counter or checksum.
NEEDS_E2E = {"bad_crc", "counter_freeze", "counter_jump"}
KINDS = set(KIND_KEYS)
BUS_LEVEL = {"blackout", "inject", "flood", "random", "replay"}  # not tied to one forwarded message
NO_MESSAGE = {"blackout", "flood", "random"}


class ScenarioError(ValueError):
    pass


def e2e_specs(db, tables=None, where=""):
    """Each message's E2E: from the DBC's attributes (the bench's CRC-8 SAE J1850 and counter),
    replaced by a ``[bus.e2e.<Message>]`` table of ``tables`` where there is one (a bsg-hil
    scenario's, :func:`resolve_config`). ``db``: a cantools database, or the list of them one
    per DBC file (:func:`load_dbc`'s second value: attribute definitions are per file)."""
    per_file = db if isinstance(db, list) else [db]
    specs = {m.name: e2e.e2e_spec(m, d) for d in per_file for m in d.messages}
    messages = {m.name: m for d in per_file for m in d.messages}
    for name, table in (tables or {}).items():
        m = messages.get(name)
        if m is None:
            raise ScenarioError(f"{where}: [bus.e2e.{name}]: no message {name!r} in the DBC")
        try:
            specs[name] = e2e.spec_from_config(m, table, f"{where}: [bus.e2e.{name}]")
        except e2e.ConfigError as err:
            raise ScenarioError(str(err)) from None
    return specs


def _bsg_hil(given):
    if given:
        return given
    if os.environ.get("BSG_HIL"):
        return os.environ["BSG_HIL"]
    found = shutil.which("bsg-hil")
    if found:
        return found
    built = os.path.join(os.path.dirname(__file__), "..", "..", "target", "release", "bsg-hil")
    return built if os.path.exists(built) else None


def resolve_config(path, bsg_hil=None):
    """The DBC files and ``[bus.e2e]`` tables of a bsg-hil scenario, as ``bsg-hil config``
    resolves it (includes merged, paths absolute): one reading of the file, bsg-hil's own."""
    exe = _bsg_hil(bsg_hil)
    if exe is None:
        raise ScenarioError(f"{path}: --config runs `bsg-hil config` to read the scenario: give --bsg-hil PATH, "
                            "set BSG_HIL, or put bsg-hil on PATH")
    try:
        p = subprocess.run([exe, "config", str(path)], capture_output=True, text=True, timeout=120)
    except OSError as err:
        raise ScenarioError(f"{path}: cannot run {exe}: {err}") from None
    if p.returncode != 0:
        raise ScenarioError(f"{path}: `bsg-hil config` refused it (exit {p.returncode}):\n{p.stderr.strip()}")
    bus = tomllib.loads(p.stdout).get("bus", {})
    dbc = bus.get("dbc")
    files = [dbc] if isinstance(dbc, str) else list(dbc or [])
    if not files:
        raise ScenarioError(f"{path}: key 'bus.dbc': the scenario names no DBC file")
    return files, bus.get("e2e", {})


def _attr(db, m, name):
    """A message attribute's value, its own or the definition's default, and the ENUM choices
    (None where it has none)."""
    own = (m.dbc.attributes if m.dbc else {}).get(name)
    definition = (db.dbc.attribute_definitions if db.dbc else {}).get(name)
    v = own.value if own is not None else definition.default_value if definition is not None else None
    choices = getattr(definition, "choices", None)
    if choices and isinstance(v, (int, float)) and float(v).is_integer() and 0 <= v < len(choices):
        v = choices[int(v)]
    return v, choices


def is_fd(db, m):
    """Whether a message goes as CAN FD frames, as the bench reads the DBC (src/dbc/mod.rs
    `frame_format`): a `VFrameFormat` label ending in `CAN_FD`, without an ENUM Vector's indices
    14 and 15, and always more than 8 bytes."""
    v, choices = _attr(db, m, "VFrameFormat")
    if isinstance(v, str):
        declared = v.endswith("CAN_FD")
    else:
        declared = not choices and v in (14, 15)
    return declared or m.length > 8


def brs(db, m):
    """A CAN FD message's bit-rate switch as the bench reads the DBC: `CANFD_BRS` (its own value
    or the default; an ENUM's index or label), on without one (Vector's default)."""
    v, _ = _attr(db, m, "CANFD_BRS")
    if v is None:
        return True
    if isinstance(v, (int, float)):
        return v == 1
    return str(v).strip().lower() in ("1", "on", "yes")


def load_dbc(files):
    """One cantools database of one or more DBC files (later files add their messages), and
    each file's own (cantools keeps one file's attribute definitions: the E2E attributes of the
    others would be lost; :func:`e2e_specs` reads each file's)."""
    db = cantools.database.Database()
    for f in files:
        db.add_dbc_file(f)
    return db, [cantools.database.load_file(f) for f in files]


def load_scenario(path, db, specs=None):
    """Returns (faults, bus) where bus is the ``[bus]`` table or None. Every key of every fault
    is checked (name, type, range, the DBC message and signals it names, the E2E fields it
    works on); the first error is a :class:`ScenarioError` naming the file, the fault and the
    key. ``specs``: each message's E2E (:func:`e2e_specs`; default: the DBC's attributes)."""
    if specs is None:
        specs = e2e_specs(db)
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
        if not isinstance(bus, dict):
            raise ScenarioError(f"{path}: bus must be a table [bus]")
        extra = set(bus) - {"bitrate", "tx_queue_len"}
        if extra:
            raise ScenarioError(f"{path}: [bus] key {sorted(extra)[0]!r}: unknown (bitrate, tx_queue_len)")
        ok, what = _num(0, 10e6, lo_open=True)
        if not ok(bus.get("bitrate")):
            raise ScenarioError(f"{path}: [bus] key 'bitrate': must be {what} bit/s")
        ok, what = _num(1, 10_000, integer=True)
        if "tx_queue_len" in bus and not ok(bus["tx_queue_len"]):
            raise ScenarioError(f"{path}: [bus] key 'tx_queue_len': must be {what}")
    faults = data.get("fault", [])
    if not isinstance(faults, list) or not all(isinstance(f, dict) for f in faults):
        raise ScenarioError(f"{path}: fault must be an array of tables [[fault]]")
    for i, f in enumerate(faults):
        k = f.get("kind")
        where = f"{path}: fault {i}"
        if not isinstance(k, str) or k not in KINDS:
            raise ScenarioError(f"{where}: key 'kind': {k!r} is not one of {sorted(KINDS)}")
        where = f"{path}: fault {i} ({k})"
        allowed = {**COMMON, **KIND_KEYS[k]}
        for key in NOT_FOR.get(k, ()):
            allowed.pop(key)
        for key, v in f.items():
            if key not in allowed:
                raise ScenarioError(f"{where}: key {key!r}: unknown for {k} (known: {', '.join(sorted(allowed))})")
            check, what = allowed[key]
            if not check(v):
                raise ScenarioError(f"{where}: key {key!r}: {v!r} must be {what}")
        for key in ("at_s",) + REQUIRED.get(k, ()):
            if key not in f:
                raise ScenarioError(f"{where}: key {key!r}: missing")
        if "duration_s" in f and "count" in f:
            raise ScenarioError(f"{where}: key 'count': give duration_s or count, not both")
        m = None
        if k not in NO_MESSAGE:
            if "message" not in f:
                raise ScenarioError(f"{where}: key 'message': missing")
            try:
                m = db.get_message_by_name(f["message"])
            except KeyError:
                raise ScenarioError(f"{where}: key 'message': {f['message']!r} is not in the DBC") from None
        names = {s.name for s in m.signals} if m is not None else set()
        # What each kind works on: the checksum (bad_crc, an inject with a bad one) or the counter
        # (freeze, jump, an inject with a wrong one), in the message's own scheme.
        mode = f.get("e2e", "valid") if k == "inject" else None
        needs = {"bad_crc": "checksum", "counter_freeze": "counter", "counter_jump": "counter"}.get(k) \
            or {"bad_crc": "checksum", "wrong_counter": "counter"}.get(mode)
        spec = specs.get(m.name) if m is not None else None
        if needs is not None:
            what = "kind" if k in NEEDS_E2E else "e2e"
            if spec is None:
                raise ScenarioError(f"{where}: key {what!r}: {m.name} has no E2E counter and checksum to work on")
            if (spec.crc_signal if needs == "checksum" else spec.counter_signal) is None:
                raise ScenarioError(f"{where}: key {what!r}: {m.name}'s E2E ({spec.scheme}) has no {needs} to work on")
        if k == "counter_jump" and f.get("jump", 5) >= spec.modulus:
            raise ScenarioError(
                f"{where}: key 'jump': {f.get('jump', 5)} is a turn or more of {m.name}'s counter "
                f"({spec.modulus} values): give a jump below {spec.modulus}")
        if "signal" in f and f["signal"] not in names:
            raise ScenarioError(f"{where}: key 'signal': {m.name} has no signal {f['signal']!r}")
        for sig, v in f.get("signals", {}).items():
            if sig not in names:
                raise ScenarioError(f"{where}: key 'signals.{sig}': {m.name} has no such signal")
            if not _num()[0](v):
                raise ScenarioError(f"{where}: key 'signals.{sig}': {v!r} must be a number")
        if k == "corrupt":
            bits = f.get("bits", [17])
            width = 8 * m.length
            if isinstance(bits, list):
                if not bits or not all(_num(0, width - 1, integer=True)[0](b) for b in bits):
                    raise ScenarioError(f"{where}: key 'bits': a list of bit positions in [0, {width - 1}] ({m.name} has {m.length} bytes)")
            elif not _num(1, width, integer=True)[0](bits):
                raise ScenarioError(f"{where}: key 'bits': a list of bit positions or a number of random bits in [1, {width}]")
        if k in ("inject", "override") and m is not None:
            values = dict(f.get("signals", {}))
            if k == "override":
                values = {f["signal"]: f["value"]}
            for sig, v in values.items():
                s = m.get_signal_by_name(sig)
                if s.minimum is not None and s.maximum is not None and not (s.minimum == s.maximum == 0) \
                        and not s.minimum <= v <= s.maximum:
                    # Out-of-range values are a fault of their own (the receiver must reject them);
                    # they must still fit the signal's bits.
                    raw = (v - s.offset) / s.scale
                    lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
                    if not lo <= round(raw) <= hi:
                        raise ScenarioError(f"{where}: key {'value' if k == 'override' else 'signals.' + sig!r}: {v} does not fit in {m.name}.{sig}'s {s.length} bits")
        # The counter and checksum are written by the gateway after a fault's values: a fault
        # that sets them would change nothing it names.
        # (An override or stuck of the counter is a counter fault, the checksum made valid over
        # it; an inject writes its own counter by its `e2e`.)
        e2e_sigs = {spec.crc_signal} - {None} if spec is not None else set()
        if spec is not None and spec.nibble_bit is not None:
            # A 4-bit signal exactly over profile 1's data ID nibble (its lowest bit there).
            e2e_sigs |= {s.name for s in m.signals if s.length == 4 and spec.nibble_bit == (
                s.start if s.byte_order == "little_endian" else s.start - 3)}
        used = ([("signal", f["signal"])] if k in ("override", "stuck") and "signal" in f else []) \
            + [(f"signals.{sig}", sig) for sig in f.get("signals", {})]
        for key, sig in used:
            if sig in e2e_sigs or (key != "signal" and spec is not None and sig == spec.counter_signal):
                what = "checksum or data ID nibble" if key == "signal" else "counter, checksum or data ID nibble"
                raise ScenarioError(
                    f"{where}: key '{key}': {sig} is {m.name}'s E2E {what}, which "
                    "the gateway writes itself: use bad_crc, counter_freeze, counter_jump or inject's e2e")
        if k == "corrupt" and isinstance(f.get("bits"), list):
            seen = set()
            for b in f["bits"]:
                if b in seen:
                    raise ScenarioError(f"{where}: key 'bits': bit {b} given twice: flipped twice it is unchanged")
                seen.add(b)
        if k == "dlc" and f["dlc"] == m.length:
            raise ScenarioError(f"{where}: key 'dlc': {f['dlc']} is {m.name}'s own length: nothing would change")
        if k in ("inject", "replay") and "every_s" in f and "count" not in f:
            raise ScenarioError(f"{where}: key 'every_s': the period between repeats: it needs a count "
                                "(without one the fault sends once)")
        if k == "flood" and bus is None:
            raise ScenarioError(f"{where}: key 'load': a flood needs [bus] bitrate (a vcan has no bus load of its own)")
        if k == "random" and "duration_s" not in f and "count" not in f:
            raise ScenarioError(f"{where}: key 'duration_s': random needs duration_s or count")
    return faults, bus


class Gateway:
    """Forwards frames between two buses and applies faults. The hot path (a frame no fault
    targets) does a dictionary lookup and a send; DBC work is done once, at start-up."""

    def __init__(self, a, b, db, faults, log, bus_cfg=None, interface="socketcan", specs=None):
        # CAN FD frames pass as they came (FD, bit-rate switch) on the interfaces that carry them.
        fd = {"fd": True} if interface in ("socketcan", "udp_multicast") else {}
        self.bus = {"a": can.Bus(interface=interface, channel=a, receive_own_messages=False, **fd),
                    "b": can.Bus(interface=interface, channel=b, receive_own_messages=False, **fd)}
        self.failure = None  # the first exception of any thread: the run is void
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
        self.send_failed = 0  # frames the interface refused (counted in the summary)
        self.events = []  # faults applied, written to the log at the end (no I/O per frame)
        self.by_id = {m.frame_id: m for m in db.messages}
        self.specs = specs if specs is not None else e2e_specs(db)
        self.targeted = {f["message"] for f in faults if f["kind"] not in BUS_LEVEL}
        self.counted = {f["message"] for f in faults if f["kind"] == "inject"}
        # replay: (direction, message) -> fault indices that capture a frame to resend
        self.captures = {}
        for i, f in enumerate(faults):
            if f["kind"] == "replay":
                d = "a_to_b" if f.get("direction", "to_b") == "to_b" else "b_to_a"
                self.captures.setdefault((d, f["message"]), []).append(i)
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
        """Writes ``counter`` (modulo the counter's values) and the checksum of the message's
        scheme into ``data``."""
        spec = self.specs[m.name]
        if spec is None:
            return data
        if counter is not None and spec.counter_bits:
            e2e.set_bits(data, spec.counter_bits, counter % spec.modulus)
        if spec.crc_byte is not None:
            e2e.write_crc(spec, data)
        return data

    def counter_of(self, m, data):
        spec = self.specs[m.name]
        if spec is None or not spec.counter_bits:
            return None
        return e2e.get_bits(data, spec.counter_bits)

    def modulus(self, m):
        spec = self.specs[m.name]
        return spec.modulus if spec is not None and spec.counter_bits else 16

    def transform(self, direction, frame):
        """Returns [(delay_s, frame)] to send (empty: dropped)."""
        t = self.now()
        m = self.message_of(frame)
        out = [(0.0, frame)]
        released = []
        for i, f in enumerate(self.faults):
            if f["kind"] in BUS_LEVEL and f["kind"] != "blackout":
                continue
            if f.get("direction", direction) != direction:
                continue
            if f["kind"] != "blackout" and (m is None or m.name != f["message"]):
                continue
            held = self.state[i].pop("held", None) if f["kind"] == "reorder" else None
            if held is not None:
                # The next frame of the message goes first, then the one held back (as it was:
                # later faults change the current frame only).
                self.record(None, "reorder_release", m.name, frame.arbitration_id, fault_of=i)
                released.append((0.0, held))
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
                return released
            if k == "delay":
                self.record(i, k, name, frame.arbitration_id, delay_s=f["delay_s"])
                out = [(d + f["delay_s"], fr) for d, fr in out]
                continue
            if k == "reorder":
                self.state[i]["held"] = frame
                self.record(i, k, name, frame.arbitration_id)
                return released
            if k == "duplicate":
                self.record(i, k, name, frame.arbitration_id)
                out = out + out
                continue
            if k == "corrupt":
                bits = f.get("bits", [17])
                width = 8 * len(data)
                if isinstance(bits, int):  # that many random bits of this frame
                    bits = sorted(self.rng[i].sample(range(width), min(bits, width)))
                bits = [b for b in bits if b < width]
                for b in bits:
                    data[b // 8] ^= 1 << (b % 8)
                self.record(i, k, name, frame.arbitration_id, bits=bits)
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
                c = (self.counter_of(m, data) + f.get("jump", 5)) % self.modulus(m)
                data = self.reprotect(m, data, c)
                self.record(i, k, name, frame.arbitration_id, counter=c)
            elif k in ("override", "stuck"):
                values = m.decode(bytes(data), decode_choices=False, scaling=True)
                st = self.state[i]
                v = f["value"] if k == "override" else st.setdefault("value", values[f["signal"]])
                values[f["signal"]] = v
                data = bytearray(m.encode(values, scaling=True, strict=False))
                # The counter as the frame now carries it (its own, or the value given when the
                # override is of the counter signal), the checksum recomputed over it.
                data = self.reprotect(m, data, self.counter_of(m, data))
                self.record(i, k, name, frame.arbitration_id, signal=f["signal"], value=v)
            elif k == "dlc":
                n = f["dlc"]
                data = (data + bytearray(8))[:n]
                self.record(i, k, name, frame.arbitration_id, dlc=n)
            frame = can.Message(arbitration_id=frame.arbitration_id, is_extended_id=frame.is_extended_id, data=bytes(data),
                                is_fd=frame.is_fd, bitrate_switch=frame.bitrate_switch)
            out = [(d, frame) for d, _ in out]
        return out + released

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
            if m is not None and self.captures:
                for i in self.captures.get((direction, m.name), ()):
                    f = self.faults[i]
                    if "frame" not in self.state[i] and self.now() >= f["at_s"]:
                        self.state[i]["frame"] = frame
                        self.record(None, "replay_capture", m.name, frame.arbitration_id, fault_of=i, data=bytes(frame.data).hex())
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
            with self.lock:
                self.send_failed += 1
                first = self.send_failed == 1
            if first:
                print(f"gateway: send on {side} failed: {e} (counted as send_failed)", file=sys.stderr)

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
            n = self.modulus(m)
            # A wrong counter: 7 ahead; on a 1-bit counter (7 ahead is the next one) the last again.
            counter = (last + 1 if mode != "wrong_counter" else last + 7 if n > 2 else last) % n
            data = self.reprotect(m, data, counter)
            if mode == "bad_crc":
                data[self.specs[m.name].crc_byte] ^= 0x5A
        fd = is_fd(self.db, m) or len(data) > 8
        return can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=bytes(data),
                           is_fd=fd, bitrate_switch=fd and brs(self.db, m)), mode

    def injector(self):
        """Bus-level injectors, in time order: injected messages, random frames, floods."""
        jobs = []  # (time after t0, fault index, n)
        for i, f in enumerate(self.faults):
            if f["kind"] in ("inject", "random"):
                jobs.append((f["at_s"], i, 0))
            elif f["kind"] == "replay":
                jobs.append((f["at_s"] + f.get("replay_after_s", 0.1), i, 0))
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
            elif f["kind"] == "replay":
                frame = self.state[i].get("frame")
                m = self.db.get_message_by_name(f["message"])
                if frame is None:
                    # The scenario's replay cannot happen: the run is void, say so.
                    self.record(None, "replay_nothing_captured", m.name, m.frame_id, fault_of=i)
                    with self.lock:
                        if self.failure is None:
                            self.failure = f"replay fault {i}: no frame of {m.name} was captured by its replay time"
                    self.stop.set()
                    return
                self.emit(side, frame, f"tester{i}")
                self.record(i, "replay", m.name, m.frame_id, data=bytes(frame.data).hex())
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
            threading.Thread(target=self.guarded, args=("flood sender", self.flood_sender, i, f, side), daemon=True).start()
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

    def guarded(self, name, fn, *args):
        """Runs a thread's work; any exception voids the run: it is kept, and everything stops."""
        try:
            fn(*args)
        except BaseException:
            import traceback
            with self.lock:
                if self.failure is None:
                    self.failure = f"{name} thread: {traceback.format_exc()}"
            self.stop.set()

    def run(self, duration_s):
        """Forwards until ``duration_s`` or SIGINT. Raises :class:`GatewayFailure` if a thread
        failed (the faults applied until then are still logged)."""
        # Forwarding is a real-time job too: short GIL slices, and SCHED_FIFO where permitted.
        sys.setswitchinterval(0.0002)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
        except (PermissionError, OSError, AttributeError) as e:
            print(f"gateway: SCHED_FIFO not available ({e}); forwarding at normal priority", file=sys.stderr)
        work = [("forwarding a_to_b", self.forward, "a", "b", "a_to_b"),
                ("forwarding b_to_a", self.forward, "b", "a", "b_to_a"),
                ("delay", self.delayed), ("injector", self.injector)]
        threads = [threading.Thread(target=self.guarded, args=w, daemon=True) for w in work]
        for th in threads:
            th.start()
        print("READY", flush=True)
        deadline = time.monotonic() + duration_s
        try:
            while time.monotonic() < deadline and not self.stop.is_set():
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        self.stop.set()
        for th in threads:
            th.join(timeout=1)
        for b in self.bus.values():
            b.shutdown()
        self.write_log()
        if self.failure is not None:
            raise GatewayFailure(self.failure)


class GatewayFailure(RuntimeError):
    """A thread of the gateway failed: the faults it was to apply did not all happen."""


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bsghil_tools.gateway", description=__doc__.splitlines()[0])
    ap.add_argument("--a", default="vcan0", help="the ECU's interface")
    ap.add_argument("--b", default="vcan1", help="the plant's interface")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--dbc", help="the DBC; E2E from its attributes (the bench's CRC-8 SAE J1850 and counter)")
    src.add_argument("--config", help="a bsg-hil scenario (a vendor's): its DBC files and each message's [bus.e2e] "
                                      "scheme, as `bsg-hil config` resolves them")
    ap.add_argument("--bsg-hil", help="the bsg-hil binary --config runs (default: $BSG_HIL, bsg-hil on PATH, "
                                      "target/release/bsg-hil)")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--log", required=True, help="JSON lines, one per fault applied")
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--interface", default="socketcan", help="python-can interface of --a and --b (socketcan; virtual for tests)")
    ap.add_argument("--summary", help="write the run's summary (faults applied, frames forwarded, wire statistics) here as JSON")
    a = ap.parse_args(argv)
    try:
        if a.config:
            files, tables = resolve_config(a.config, a.bsg_hil)
            db, per_file = load_dbc(files)
            specs = e2e_specs(per_file, tables, a.config)
        else:
            db = cantools.database.load_file(a.dbc)
            specs = e2e_specs(db)
        faults, bus_cfg = load_scenario(a.scenario, db, specs)
    except ScenarioError as e:
        print(f"gateway: {e}", file=sys.stderr)
        return 2
    with open(a.log, "w") as log:
        gw = Gateway(a.a, a.b, db, faults, log, bus_cfg, interface=a.interface, specs=specs)
        try:
            gw.run(a.duration_s)
        except GatewayFailure as e:
            print(f"gateway: a thread failed, so this run's faults are not what the scenario says; stopping.\n{e}", file=sys.stderr)
            return 1
        summary = {"applied": gw.applied, "forwarded": gw.forwarded, "send_failed": gw.send_failed,
                   "wire": gw.wire_summary()}
        print(json.dumps(summary), file=sys.stderr)
        if a.summary:
            with open(a.summary, "w") as f:
                json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
