"""What an agent has heard from the others: filter and state messages, and per-link statistics.

Filled from zenoh's callback threads, read by the agent's loop: one condition variable guards
it. Per sender and message kind a :class:`LinkStats` counts what arrived, what never did
(``lost``: gaps in the sender's tick sequence not filled later), what arrived out of order
(``reordered``: a tick below the highest seen), what arrived after the agent had needed it
(``late``), duplicates, and the one-way latency (receiver's wall clock minus the sender's ``t_sent``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_ptpf.agent.wire import Packet, decode, decode_clock

#: filter messages kept per sender (a catch-up after a stall reads back at most this many ticks)
HISTORY = 64
#: latency samples kept per link (the first ones; enough for p50/p99)
LATENCY_SAMPLES = 20_000


@dataclass
class LinkStats:
    received: int = 0
    lost: int = 0
    reordered: int = 0
    late: int = 0
    duplicates: int = 0
    top: int = -(2**62)
    missing: set[int] = field(default_factory=set)
    latency_s: list[float] = field(default_factory=list)

    def arrived(self, tick: int, latency: float) -> None:
        self.received += 1
        if len(self.latency_s) < LATENCY_SAMPLES:
            self.latency_s.append(latency)
        if self.top == -(2**62):
            self.top = tick
            return
        if tick > self.top:
            gap = range(self.top + 1, tick)
            self.lost += len(gap)
            if len(gap) <= HISTORY:
                self.missing.update(gap)
            self.top = tick
        elif tick == self.top:
            self.duplicates += 1
        else:
            self.reordered += 1
            if tick in self.missing:
                self.missing.discard(tick)
                self.lost -= 1
            else:
                self.duplicates += 1
        if len(self.missing) > 4 * HISTORY:  # forget gaps too old to be filled
            self.missing = {k for k in self.missing if k > self.top - HISTORY}

    def as_dict(self) -> dict[str, Any]:
        lat = np.asarray(self.latency_s) * 1e3
        return {"received": self.received, "lost": self.lost, "reordered": self.reordered,
                "late": self.late, "duplicates": self.duplicates,
                "latency_ms": ({"count": int(lat.size), "p50": float(np.percentile(lat, 50)),
                                "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}
                               if lat.size else {"count": 0})}


class Inbox:
    """Messages from the other agents of one mission, for agent ``index`` (0-based) of ``count``."""

    def __init__(self, index: int, count: int) -> None:
        self.index, self.count = index, count
        self.cv = threading.Condition()
        self.filters: dict[int, dict[int, Packet]] = {}
        self.states: dict[int, Packet] = {}
        self.last_heard: dict[int, float] = {}  # sender -> newest t_mission heard
        self.links: dict[tuple[int, str], LinkStats] = {}
        self.needed: dict[int, int] = {}  # sender -> highest filter tick already used (or given up)
        self.ready: dict[int, float] = {}
        self.go: float | None = None
        self.malformed = 0

    def on_message(self, _key: str, payload: bytes) -> None:
        try:
            p = decode(payload)
        except ValueError:
            self.malformed += 1
            return
        if p.agent == self.index:  # zenoh delivers our own publications too
            return
        if not 0 <= p.agent < self.count:
            self.malformed += 1
            return
        latency = time.time() - p.t_sent
        with self.cv:
            st = self.links.setdefault((p.agent, p.kind), LinkStats())
            st.arrived(p.tick, latency)
            self.last_heard[p.agent] = max(self.last_heard.get(p.agent, -np.inf), p.t_mission)
            if p.kind == "filter":
                if p.tick <= self.needed.get(p.agent, -(2**62)):
                    st.late += 1
                held = self.filters.setdefault(p.agent, {})
                held[p.tick] = p
                if len(held) > HISTORY:
                    for old in sorted(held)[:-HISTORY]:
                        del held[old]
            else:
                prev = self.states.get(p.agent)
                if prev is None or p.tick > prev.tick:
                    self.states[p.agent] = p
            self.cv.notify_all()

    def on_clock(self, _key: str, payload: bytes) -> None:
        try:
            kind, agent, value, _ts = decode_clock(payload)
        except ValueError:
            self.malformed += 1
            return
        if not 0 <= agent < self.count:
            self.malformed += 1
            return
        with self.cv:
            if kind == "ready":
                self.ready.setdefault(agent, value)  # the first word counts: all agents agree
            elif self.go is None:
                self.go = value
            self.cv.notify_all()

    def wait_for(self, senders: list[int], tick: int, deadline: float) -> None:
        """Until every sender's filter message of ``tick`` is in, or ``deadline`` (monotonic)."""
        with self.cv:
            while True:
                if all(tick in self.filters.get(j, {}) for j in senders):
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self.cv.wait(left)

    def link_report(self) -> list[dict[str, Any]]:
        with self.cv:
            return [{"from": j + 1, "to": self.index + 1, "kind": kind, **st.as_dict()}
                    for (j, kind), st in sorted(self.links.items())]
