"""Publish/subscribe for the agents: zenoh, and a wrapper that loses and delays messages.

:class:`ZenohBus` is the real transport. :class:`LossyBus` wraps any bus and drops a fraction of
the *outgoing* messages and delays the rest (a seeded RNG: a test run is repeatable), in our
transport and not in zenoh's, so the same code is exercised against any zenoh deployment
(``distributed.drop`` / ``latency`` / ``jitter`` in the mission, or ``gcs-ptpf agent --drop``).
"""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

Handler = Callable[[str, bytes], None]


class Bus(Protocol):
    def put(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key_expr: str, handler: Handler) -> None: ...

    def close(self) -> None: ...


def zenoh_config(path: str | Path | None = None, listen: list[str] | None = None,
                 connect: list[str] | None = None) -> Any:
    """A zenoh configuration: the file ``path`` (JSON5, zenoh's own format) if given, else peer
    mode on loopback without multicast scouting, listening on ``listen`` and connecting to
    ``connect`` (zenoh endpoints, e.g. ``tcp/127.0.0.1:7451``; connections are retried until the
    other side is up)."""
    import zenoh

    if path is not None:
        try:
            return zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own error type for a bad file
            raise ValueError(f"--zenoh {path}: not a zenoh configuration: {exc}") from exc
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[" + ", ".join(f'"{e}"' for e in listen or []) + "]")
    conf.insert_json5("connect/endpoints", "[" + ", ".join(f'"{e}"' for e in connect or []) + "]")
    return conf


class ZenohBus:
    """One zenoh session; a publisher per key, declared on first use."""

    def __init__(self, config: Any) -> None:
        import zenoh

        self.session = zenoh.open(config)
        self._pubs: dict[str, Any] = {}
        self._subs: list[Any] = []
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            with self._lock:
                pub = self._pubs.get(key) or self.session.declare_publisher(key)
                self._pubs[key] = pub
        pub.put(payload)

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        def on_sample(sample: Any) -> None:
            try:
                handler(str(sample.key_expr), bytes(sample.payload.to_bytes()))
            except Exception:  # a handler bug must not kill zenoh's callback thread
                import logging

                logging.getLogger("gcs_ptpf.agent").exception("message handler failed")

        self._subs.append(self.session.declare_subscriber(key_expr, on_sample))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()


class LossyBus:
    """``inner`` with a fraction ``drop`` of the outgoing messages dropped and the others
    delayed by ``latency`` + U(0, ``jitter``) wall seconds (jitter reorders them), seeded."""

    def __init__(self, inner: Bus, drop: float = 0.0, latency: float = 0.0, jitter: float = 0.0,
                 seed: int = 0) -> None:
        import numpy as np

        self.inner, self.drop, self.latency, self.jitter = inner, drop, latency, jitter
        self.rng = np.random.default_rng(seed)
        self.sent = self.dropped = 0
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._cv = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None
        if latency > 0 or jitter > 0:
            self._thread = threading.Thread(target=self._deliver, name="lossy-bus", daemon=True)
            self._thread.start()

    def put(self, key: str, payload: bytes) -> None:
        self.sent += 1
        if self.drop > 0 and self.rng.random() < self.drop:
            self.dropped += 1
            return
        if self._thread is None:
            self.inner.put(key, payload)
            return
        delay = self.latency + (self.rng.random() * self.jitter if self.jitter > 0 else 0.0)
        with self._cv:
            self._seq += 1
            heapq.heappush(self._queue, (time.monotonic() + delay, self._seq, key, payload))
            self._cv.notify()

    def _deliver(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._queue or self._queue[0][0] > time.monotonic()):
                    self._cv.wait(None if not self._queue else max(self._queue[0][0] - time.monotonic(), 0))
                if self._closed:
                    return
                _due, _s, key, payload = heapq.heappop(self._queue)
            try:
                self.inner.put(key, payload)
            except Exception:  # the session closed under us: nothing left to deliver to
                return

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        self.inner.subscribe(key_expr, handler)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.inner.close()


class LocalBus:
    """An in-process bus (synchronous delivery; ``*`` matches one key segment): several agents
    in one process for tests and the benchmark's law-only cost, no network involved."""

    def __init__(self) -> None:
        self._subs: list[tuple[list[str], Handler]] = []

    def put(self, key: str, payload: bytes) -> None:
        parts = key.split("/")
        for pattern, handler in list(self._subs):
            if len(pattern) == len(parts) and all(p in ("*", k) for p, k in zip(pattern, parts,
                                                                                 strict=True)):
                handler(key, payload)

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        self._subs.append((key_expr.split("/"), handler))

    def close(self) -> None:
        self._subs.clear()
