"""Link faults on demand: packet loss, latency and jitter each way, silence and death.

Loss is an independent draw per packet (a Bernoulli channel), the same probability in each
direction. Latency and jitter are in *simulated* time (a ground station paced by the vehicles'
``time_boot_ms`` sees them scaled consistently under ``--speedup``); jitter is uniform in
``[-jitter, +jitter]`` around the latency, clipped at zero, and, as with ``netem``, it may
reorder packets. A silenced vehicle keeps flying but its radio is dead both ways; a killed one
has lost its autopilot: its sockets close and its motors stop.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass
from typing import Any


@dataclass
class LinkFaults:
    """Faults configured for one vehicle's link."""

    loss: float = 0.0  # probability of dropping each packet, each way
    latency: float = 0.0  # s, simulated time
    jitter: float = 0.0  # s, uniform +-
    silenced: bool = False
    killed: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be a probability in [0, 1], got {self.loss!r}")
        if self.latency < 0 or self.jitter < 0:
            raise ValueError("latency and jitter must be >= 0")

    @property
    def delays(self) -> bool:
        return self.latency > 0 or self.jitter > 0


class FaultInjector:
    """Draws the fate of each packet: dropped (None) or delivered after a delay (s)."""

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = random.Random(seed)

    def fate(self, f: LinkFaults) -> float | None:
        if f.loss > 0.0 and self.rng.random() < f.loss:
            return None
        if not f.delays:
            return 0.0
        d = f.latency
        if f.jitter > 0.0:
            d += self.rng.uniform(-f.jitter, f.jitter)
        return max(0.0, d)


class DelayLine:
    """Packets held back by latency, released in order of due time (simulated)."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Any]] = []
        self._seq = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, due: float, item: Any) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (due, self._seq, item))

    def next_due(self) -> float:
        return self._heap[0][0] if self._heap else float("inf")

    def pop_due(self, t: float) -> list[Any]:
        out = []
        h = self._heap
        while h and h[0][0] <= t:
            out.append(heapq.heappop(h)[2])
        return out

    def clear(self) -> None:
        self._heap.clear()
