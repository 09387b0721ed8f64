"""Distributed mode: each agent's law on its own process or machine, messages over eclipse-zenoh.

The control law needs, per agent, only the agent's own state and its in-neighbours' filter
messages (:class:`~gcs_ptpf.core.filters.FilterMessage`, 12 numbers: q1, q2, F1, F2). A
:class:`ZenohAgent` wraps one :class:`~gcs_ptpf.core.law.AgentLaw`: after its step at tick ``k``
it publishes its message on ``<prefix>/filter/<agent>``; at tick ``k + 1`` it steps with its
in-neighbours' tick-``k`` messages, exactly what the vectorised :class:`FormationLaw` computes
(tests/test_distributed.py checks the two agree to 1e-12 across zenoh sessions on loopback).

Wire format (little endian): ``int64 tick, uint32 agent, 12 x float64`` = 108 bytes. A message
that does not decode, is from the wrong agent, or is older than what is held is dropped and
counted. If a neighbour's message for the previous tick is missing when a tick is due, the agent
waits up to ``timeout`` and then steps with the newest message it has (its age is reported): a
late neighbour degrades the estimate, it does not stop the vehicle.
"""

from __future__ import annotations

import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.filters import FilterMessage
from gcs_ptpf.core.law import AgentLaw, LawOutput, Obstacles

WIRE = struct.Struct("<qI12d")
#: messages kept per in-neighbour (a neighbour may publish tick k before this agent steps k - 1)
HISTORY = 4


def encode(tick: int, agent: int, message: FilterMessage) -> bytes:
    """One agent's message for one tick, as published."""
    return WIRE.pack(tick, agent, *np.asarray(message.data, dtype=float).ravel())


def decode(payload: bytes) -> tuple[int, int, FilterMessage]:
    """Inverse of :func:`encode`; ``ValueError`` for a payload of the wrong size or non-finite."""
    if len(payload) != WIRE.size:
        raise ValueError(f"filter message must be {WIRE.size} bytes, got {len(payload)}")
    tick, agent, *vals = WIRE.unpack(payload)
    data = np.array(vals).reshape(4, 3)
    if not np.all(np.isfinite(data)):
        raise ValueError("filter message has non-finite values")
    return tick, agent, FilterMessage(data)


def loopback_config(listen_port: int | None = None, connect_ports: tuple[int, ...] = ()) -> Any:
    """A zenoh peer configuration on 127.0.0.1 only (no multicast scouting)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints",
                      f'["tcp/127.0.0.1:{listen_port}"]' if listen_port is not None else "[]")
    conf.insert_json5("connect/endpoints",
                      "[" + ", ".join(f'"tcp/127.0.0.1:{p}"' for p in connect_ports) + "]")
    return conf


@dataclass
class ZenohAgent:
    """One agent of the formation, exchanging filter messages over a zenoh session."""

    law: AgentLaw
    session: Any
    prefix: str = "ptpf"
    timeout: float = 1.0
    dropped: int = 0
    _inbox: dict[int, dict[int, FilterMessage]] = field(default_factory=dict)  # agent -> tick -> msg
    _lock: threading.Condition = field(default_factory=threading.Condition)
    _subs: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.index = self.law.index
        self._pub = self.session.declare_publisher(self.key(self.index))
        for j in self.law.in_neighbours:
            self._subs.append(self.session.declare_subscriber(self.key(j), self._receive))

    def key(self, agent: int) -> str:
        return f"{self.prefix}/filter/{agent + 1}"

    def _receive(self, sample: Any) -> None:
        try:
            tick, agent, msg = decode(bytes(sample.payload.to_bytes()))
        except ValueError:
            self.dropped += 1
            return
        if agent not in self.law.weights:
            self.dropped += 1
            return
        with self._lock:
            held = self._inbox.setdefault(agent, {})
            if tick in held or (held and tick < min(held)):
                self.dropped += 1  # a duplicate, or older than everything kept
                return
            held[tick] = msg
            for old in sorted(held)[:-HISTORY]:
                del held[old]
            self._lock.notify_all()

    def start(self, t0: float = 0.0) -> None:
        """Initial state, published as tick -1 (what the neighbours use at tick 0)."""
        self._pub.put(encode(-1, self.index, self.law.start(t0)))

    def _messages_for(self, tick: int) -> tuple[dict[int, FilterMessage], int]:
        """Each in-neighbour's message of ``tick`` (waiting up to ``timeout`` for it), else its
        newest older one; and how many ticks old the oldest used is."""
        deadline = time.monotonic() + self.timeout
        with self._lock:
            while True:
                ready = all(tick in self._inbox.get(j, {}) for j in self.law.weights)
                left = deadline - time.monotonic()
                if ready or left <= 0:
                    break
                self._lock.wait(left)
            chosen: dict[int, FilterMessage] = {}
            lag = 0
            for j in self.law.weights:
                held = self._inbox.get(j, {})
                usable = [k for k in held if k <= tick]
                if not usable:
                    raise TimeoutError(f"agent {self.index + 1}: no message yet from in-neighbour {j + 1}")
                k = max(usable)
                chosen[j] = held[k]
                lag = max(lag, tick - k)
        return chosen, lag

    def step(self, tick: int, t: float, P: NDArray[np.float64], Q: NDArray[np.float64],
             obstacles: Obstacles | None = None) -> tuple[LawOutput, int]:
        """Tick ``tick`` at mission time ``t``: step with the neighbours' tick-1 messages, publish.

        Returns the output and how many ticks old the oldest neighbour message used was.
        """
        msgs, lag = self._messages_for(tick - 1)
        out, mine = self.law.step(t, P, Q, msgs, obstacles)
        self._pub.put(encode(tick, self.index, mine))
        return out, lag

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._pub.undeclare()
