"""Distributed mode: each agent's law on its own process or machine, messages over eclipse-zenoh.

This module is the lock-step building block (a :class:`ZenohAgent` steps when told, waiting for
its neighbours). The live agents (``gcs-ptpf agent`` / ``swarm``) use :mod:`gcs_ptpf.agent`
instead: messages carrying the sender's mission time, bounded waits and extrapolation, loss
detection and graph repair, on the live loop's machinery (docs/distributed.md).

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

Vehicle-vehicle avoidance needs the other vehicles' states, not only the in-neighbours' filters:
each agent also publishes its own mission-frame position and velocity on
``<prefix>/state/<agent>`` (``int64 tick, uint32 agent, 6 x float64`` = 60 bytes,
:func:`encode_state`) as soon as it has its tick-``k`` sample, before it steps, and steps with
every other agent's tick-``k`` state (waiting up to ``timeout``, then with the newest held; an
agent never heard from is not avoided). With every state of the tick the command is the
vectorised law's to 1e-12 (tests/test_distributed.py).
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
from gcs_ptpf.core.law import AgentLaw, LawOutput, Obstacles, StateMessage

WIRE = struct.Struct("<qI12d")
STATE_WIRE = struct.Struct("<qI6d")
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


def encode_state(tick: int, agent: int, state: StateMessage) -> bytes:
    """One agent's position and velocity for one tick, as published."""
    return STATE_WIRE.pack(tick, agent, *np.asarray(state.position, dtype=float).ravel(),
                           *np.asarray(state.velocity, dtype=float).ravel())


def decode_state(payload: bytes) -> tuple[int, int, StateMessage]:
    """Inverse of :func:`encode_state`; ``ValueError`` for a wrong size or non-finite values."""
    if len(payload) != STATE_WIRE.size:
        raise ValueError(f"state message must be {STATE_WIRE.size} bytes, got {len(payload)}")
    tick, agent, *vals = STATE_WIRE.unpack(payload)
    data = np.array(vals)
    if not np.all(np.isfinite(data)):
        raise ValueError("state message has non-finite values")
    return tick, agent, StateMessage(data[:3].copy(), data[3:].copy())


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
    _states: dict[int, dict[int, StateMessage]] = field(default_factory=dict)  # agent -> tick -> state
    _lock: threading.Condition = field(default_factory=threading.Condition)
    _subs: list[Any] = field(default_factory=list)
    _published: int = -(2**62)

    def __post_init__(self) -> None:
        self.index = self.law.index
        self._pub = self.session.declare_publisher(self.key(self.index))
        for j in self.law.in_neighbours:
            self._subs.append(self.session.declare_subscriber(self.key(j), self._receive))
        av = self.law.config.avoidance
        self.others = ([j for j in range(self.law.config.count) if j != self.index]
                       if av is not None and av.vehicles else [])
        self._state_pub = self.session.declare_publisher(self.state_key(self.index))
        for j in self.others:
            self._subs.append(self.session.declare_subscriber(self.state_key(j), self._receive_state))

    def key(self, agent: int) -> str:
        return f"{self.prefix}/filter/{agent + 1}"

    def state_key(self, agent: int) -> str:
        return f"{self.prefix}/state/{agent + 1}"

    def _receive_state(self, sample: Any) -> None:
        try:
            tick, agent, msg = decode_state(bytes(sample.payload.to_bytes()))
        except ValueError:
            self.dropped += 1
            return
        if agent == self.index or not 0 <= agent < self.law.config.count:
            self.dropped += 1
            return
        with self._lock:
            held = self._states.setdefault(agent, {})
            if tick in held or (held and tick < min(held)):
                self.dropped += 1
                return
            held[tick] = msg
            for old in sorted(held)[:-HISTORY]:
                del held[old]
            self._lock.notify_all()

    def publish_state(self, tick: int, P: NDArray[np.float64], Q: NDArray[np.float64]) -> None:
        """Publish this agent's tick-``tick`` state (once; :meth:`step` does it if not done)."""
        if tick != self._published:
            self._state_pub.put(encode_state(tick, self.index, StateMessage(np.asarray(P, dtype=float),
                                                                             np.asarray(Q, dtype=float))))
            self._published = tick

    def _states_for(self, tick: int) -> dict[int, StateMessage]:
        """Every other agent's state of ``tick`` (waiting up to ``timeout``), else its newest
        older one; agents never heard from are left out."""
        if not self.others:
            return {}
        deadline = time.monotonic() + self.timeout
        with self._lock:
            while True:
                ready = all(tick in self._states.get(j, {}) for j in self.others)
                left = deadline - time.monotonic()
                if ready or left <= 0:
                    break
                self._lock.wait(left)
            out: dict[int, StateMessage] = {}
            for j in self.others:
                usable = [k for k in self._states.get(j, {}) if k <= tick]
                if usable:
                    out[j] = self._states[j][max(usable)]
        return out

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
        self.publish_state(tick, P, Q)
        msgs, lag = self._messages_for(tick - 1)
        states = self._states_for(tick)
        out, mine = self.law.step(t, P, Q, msgs, obstacles, states)
        self._pub.put(encode(tick, self.index, mine))
        return out, lag

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._pub.undeclare()
        self._state_pub.undeclare()
