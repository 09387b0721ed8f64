"""The distributed mode's messages, as bytes on the wire (little endian, fixed size).

Every message carries the sender's mission time (``t_mission``: what the receiver ages it by, on
the swarm's shared mission clock) and its wall clock at sending (``t_sent``, Unix s: the
latency between processes of one machine; between machines only as good as their NTP).

- filter ``b"PTF1", int64 tick, uint32 agent, t_mission, t_sent, 12 x float64`` (q1, q2, F1,
  F2: the agent's filter state at ``tick``), 128 bytes;
- state ``b"PTS1", int64 tick, uint32 agent, t_mission, t_sent, 6 x float64`` (mission-frame
  position, velocity: what vehicle-vehicle avoidance needs, and every agent's heartbeat), 80 bytes;
- ready / go ``b"PTR1"`` / ``b"PTG1", uint32 agent, float64 value, t_sent``: "ready at clock
  ``value``" and "the mission starts at clock ``value``" (:mod:`gcs_ptpf.agent.start`), 24 bytes.

A payload of the wrong size, magic or with a non-finite number is refused with ``ValueError``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FILTER = struct.Struct("<4sqIdd12d")
STATE = struct.Struct("<4sqIdd6d")
CLOCK = struct.Struct("<4sIdd")
FILTER_MAGIC, STATE_MAGIC, READY_MAGIC, GO_MAGIC = b"PTF1", b"PTS1", b"PTR1", b"PTG1"


@dataclass(frozen=True)
class Packet:
    """A decoded filter or state message: ``data`` (4, 3) filter state or (2, 3) position, velocity."""

    kind: str  # "filter" or "state"
    tick: int
    agent: int  # 0-based
    t_mission: float
    t_sent: float
    data: NDArray[np.float64]


def encode_filter(tick: int, agent: int, t_mission: float, t_sent: float, data: NDArray) -> bytes:
    return FILTER.pack(FILTER_MAGIC, tick, agent, t_mission, t_sent,
                       *np.asarray(data, dtype=float).ravel())


def encode_state(tick: int, agent: int, t_mission: float, t_sent: float, P: NDArray,
                 Q: NDArray) -> bytes:
    return STATE.pack(STATE_MAGIC, tick, agent, t_mission, t_sent,
                      *np.asarray(P, dtype=float).ravel(), *np.asarray(Q, dtype=float).ravel())


def encode_clock(kind: str, agent: int, value: float, t_sent: float) -> bytes:
    return CLOCK.pack(READY_MAGIC if kind == "ready" else GO_MAGIC, agent, value, t_sent)


def decode(payload: bytes) -> Packet:
    """A filter or state message; ``ValueError`` naming what is wrong."""
    if len(payload) == FILTER.size:
        magic, tick, agent, tm, ts, *vals = FILTER.unpack(payload)
        kind, shape, want = "filter", (4, 3), FILTER_MAGIC
    elif len(payload) == STATE.size:
        magic, tick, agent, tm, ts, *vals = STATE.unpack(payload)
        kind, shape, want = "state", (2, 3), STATE_MAGIC
    else:
        raise ValueError(f"message of {len(payload)} bytes (filter {FILTER.size}, state {STATE.size})")
    if magic != want:
        raise ValueError(f"{kind} message with magic {magic!r}, expected {want!r}")
    data = np.array(vals, dtype=float).reshape(shape)
    if not (np.all(np.isfinite(data)) and np.isfinite(tm) and np.isfinite(ts)):
        raise ValueError(f"{kind} message from agent {agent + 1} has non-finite values")
    return Packet(kind, int(tick), int(agent), float(tm), float(ts), data)


def decode_clock(payload: bytes) -> tuple[str, int, float, float]:
    """``(kind, agent, value, t_sent)`` of a ready / go message; ``ValueError`` if malformed."""
    if len(payload) != CLOCK.size:
        raise ValueError(f"clock message of {len(payload)} bytes, expected {CLOCK.size}")
    magic, agent, value, ts = CLOCK.unpack(payload)
    if magic not in (READY_MAGIC, GO_MAGIC):
        raise ValueError(f"clock message with magic {magic!r}")
    if not (np.isfinite(value) and np.isfinite(ts)):
        raise ValueError("clock message has non-finite values")
    return ("ready" if magic == READY_MAGIC else "go"), int(agent), float(value), float(ts)
