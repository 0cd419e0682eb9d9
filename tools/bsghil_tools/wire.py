"""A classic CAN bus as the fault gateway emulates it on top of vcan (which has no bit rate).

Each frame occupies the wire for its worst-case length in bits (bit stuffing and the 3-bit
interframe space included, the bound of Davis et al. 2007, the same as the Rust side's
``dbc::frame_bits_worst_case``) at the configured bit rate. When the wire goes idle, every frame
pending at that instant arbitrates and the lowest identifier wins (a standard frame beats an
extended one with the same 11-bit base). Each sending node has a transmit queue of
``tx_queue_len`` frames in order (Linux's default ``txqueuelen`` for CAN is 10); a frame offered to
a full queue is refused, as ``write()`` fails with ENOBUFS on a real node, and the caller counts it.

Floods are sources on the wire itself: a frame of ``dlc`` bytes with ``can_id`` every
``bits / (bitrate * load)`` seconds between ``start_s`` and ``end_s``; a flood that falls behind
(it lost arbitration) sends back to back until it has caught up, as a node with a queue does.

The model is pure: time is passed in (seconds, any monotonic origin), nothing here sleeps or does
I/O. :meth:`Wire.advance` makes every arbitration decision up to ``now`` and returns the frames
whose last bit is sent, with that time, for the caller to deliver.
"""

from __future__ import annotations

import heapq
from collections import deque
from dataclasses import dataclass, field


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits of a classic CAN data frame with ``dlc`` data bytes on the wire."""
    n = min(max(dlc, 0), 8)
    g, s = (67, 54) if extended else (47, 34)
    return g + 8 * n + (s + 8 * n - 1) // 4


def priority(can_id: int, extended: bool) -> tuple:
    """Arbitration key: lower wins."""
    if extended:
        return (can_id >> 18, 1, can_id & 0x3FFFF)
    return (can_id, 0, 0)


@dataclass
class Flood:
    can_id: int
    dlc: int
    load: float
    start_s: float
    end_s: float
    extended: bool = False
    bits: int = 0
    period_s: float = 0.0
    next_s: float = 0.0
    sent: int = 0

    def __post_init__(self):
        if not 0 < self.load <= 1:
            raise ValueError(f"flood load {self.load} must be in (0, 1]")
        self.bits = frame_bits(self.dlc, self.extended)
        self.next_s = self.start_s

    def pending_at(self, t: float) -> bool:
        return self.next_s <= t and self.next_s < self.end_s


@dataclass
class WireStats:
    frames: int = 0
    busy_s: float = 0.0
    flood_busy_s: float = 0.0
    refused: int = 0
    max_wait_s: float = 0.0
    waits_s: list = field(default_factory=list)


class Wire:
    def __init__(self, bitrate: float, tx_queue_len: int = 10, keep_waits: bool = True):
        if bitrate <= 0:
            raise ValueError("bitrate must be positive")
        self.bitrate = float(bitrate)
        self.tx_queue_len = tx_queue_len
        self.free_s = float("-inf")  # when the wire is next idle
        self.queues: dict = {}  # node -> deque of (arrival, key, bits, payload)
        self.floods: list[Flood] = []
        self.stats = WireStats()
        self.keep_waits = keep_waits

    def add_flood(self, flood: Flood) -> None:
        flood.period_s = flood.bits / (self.bitrate * flood.load)
        self.floods.append(flood)

    def offer(self, t_s: float, node, can_id: int, dlc: int, extended: bool, payload) -> bool:
        """A frame from ``node`` is ready to send at ``t_s``. False: the node's queue is full."""
        q = self.queues.setdefault(node, deque())
        if len(q) >= self.tx_queue_len:
            self.stats.refused += 1
            return False
        q.append((t_s, priority(can_id, extended), frame_bits(dlc, extended), payload))
        return True

    def queued(self) -> int:
        return sum(len(q) for q in self.queues.values())

    def _next_event(self):
        times = [q[0][0] for q in self.queues.values() if q]
        times += [f.next_s for f in self.floods if f.next_s < f.end_s]
        return min(times) if times else None

    def advance(self, now_s: float) -> list:
        """Every arbitration up to ``now_s``; returns ``[(end_of_frame_s, payload)]``."""
        out = []
        while True:
            t = self.free_s
            # Candidates: the head of each node's queue (a node sends its frames in order) and
            # every flood with a frame due.
            best = None
            for node, q in self.queues.items():
                if q and q[0][0] <= t:
                    cand = (q[0][1], 0, node)
                    if best is None or cand < best:
                        best = cand
            for i, f in enumerate(self.floods):
                if f.pending_at(t):
                    cand = (priority(f.can_id, f.extended), 1, i)
                    if best is None or cand < best:
                        best = cand
            if best is None:
                nxt = self._next_event()
                if nxt is None or nxt > now_s:
                    return out
                self.free_s = max(t, nxt)  # the wire idles until the next frame is ready
                continue
            if t > now_s:
                return out  # an arbitration in the future: frames may still arrive before it
            _, is_flood, which = best
            if is_flood:
                f = self.floods[which]
                dur = f.bits / self.bitrate
                f.sent += 1
                f.next_s += f.period_s
                self.stats.flood_busy_s += dur
            else:
                arrival, _, bits, payload = self.queues[which].popleft()
                dur = bits / self.bitrate
                wait = t - arrival
                self.stats.max_wait_s = max(self.stats.max_wait_s, wait)
                if self.keep_waits:
                    self.stats.waits_s.append(wait)
                out.append((t + dur, payload))
            self.stats.frames += 1
            self.stats.busy_s += dur
            self.free_s = t + dur
