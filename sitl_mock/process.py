"""A mock swarm in a child process, with its ground truth in shared memory.

In one process, a ground station and a mock swarm share the interpreter lock: the mock's
physics thread delays the control loop and the other way round, which is not how a ground
station and its vehicles behave. :class:`MockProcess` runs :class:`~sitl_mock.swarm.MockSwarm`
in its own process (as ``sitl-mock`` would) and still gives tests and the demo the swarm's
ground truth: the child publishes time, positions and velocities into shared memory after every
physics step, under a sequence counter (a seqlock), and :meth:`truth` reads a consistent copy.
Faults (silence, kill, resume) and status queries go over a pipe.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl_mock.swarm import MockSwarm, Truth


def _layout(n: int) -> int:
    # [seq, t] + positions (n, 3) + velocities (n, 3), float64
    return 8 * (2 + 6 * n)


class _PublishingSwarm(MockSwarm):
    """A swarm that writes its ground truth into shared memory after each physics step."""

    def attach(self, shm: SharedMemory) -> None:
        n = self.count
        self._shm_view = np.ndarray((2 + 6 * n,), dtype=np.float64, buffer=shm.buf)

    def _step(self) -> None:
        super()._step()
        v = self._shm_view
        n = self.count
        v[0] += 1.0  # odd: writing
        v[1] = self.t
        v[2 : 2 + 3 * n] = self.plant.P.ravel()
        v[2 + 3 * n :] = self.plant.Q.ravel()
        v[0] += 1.0  # even: consistent


def _port(get: Any, i: int) -> int | None:
    try:
        return int(get(i))
    except (ValueError, TypeError):  # that transport is not served
        return None


def _child(conn: Connection, shm_name: str, kwargs: dict[str, Any], mission: Any) -> None:
    shm = SharedMemory(name=shm_name)
    try:
        try:
            swarm = (_PublishingSwarm.from_mission(mission, **kwargs) if mission is not None
                     else _PublishingSwarm(**kwargs))
        except Exception as exc:
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))
            return
        swarm.attach(shm)
        ports = [(_port(swarm.listen_port, i), _port(swarm.send_port, i), _port(swarm.tcp_port, i))
                 for i in range(swarm.count)]
        conn.send(("ready", ports))
        swarm.start()
        while True:
            cmd, args = conn.recv()
            if cmd == "stop":
                break
            try:
                if cmd == "status":
                    s = swarm.vehicle(args[0])
                    conn.send(("ok", {"mode": s.mode, "armed": s.armed, "custom_mode": s.custom_mode,
                                      "setpoint_age": s.setpoint_age, "failsafes": s.failsafes,
                                      "setpoints": dict(s.setpoints), "link": dict(s.link)}))
                else:
                    getattr(swarm, cmd)(*args)
                    conn.send(("ok", None))
            except Exception as exc:  # report, keep serving
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
        swarm.stop()
        conn.send(("stopped", {"slips": swarm.slips, "max_lag": swarm.max_lag}))
    finally:
        shm.close()


class MockProcess:
    """``MockSwarm(**kwargs)`` (or ``MockSwarm.from_mission(mission, **kwargs)``) in a child process.

    Use as a context manager. Ports, :meth:`truth`, :meth:`silence`, :meth:`kill`,
    :meth:`resume`, :meth:`vehicle_status` mirror the in-process API.
    """

    def __init__(self, count: int | None = None, *, mission: Any = None, start_timeout: float = 120.0,
                 **kwargs: Any) -> None:
        if count is None:
            if mission is None:
                raise ValueError("give count or mission")
            count = mission.vehicles.count
        self.count = count
        self._kwargs = kwargs
        self._mission = mission
        self._timeout = start_timeout
        self._shm: SharedMemory | None = None
        self._proc: mp.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self.ports: list[tuple[int | None, int | None, int | None]] = []
        self.final: dict[str, Any] = {}

    def start(self) -> MockProcess:
        ctx = mp.get_context("spawn")  # a clean interpreter: no inherited threads or sockets
        self._shm = SharedMemory(create=True, size=_layout(self.count))
        np.ndarray((2 + 6 * self.count,), dtype=np.float64, buffer=self._shm.buf)[:] = 0.0
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child, self._shm.name, self._kwargs, self._mission),
                                 daemon=True, name="sitl-mock")
        self._proc.start()
        self._conn = parent
        deadline = time.monotonic() + self._timeout
        while not parent.poll(0.1):
            if not self._proc.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the mock process died while starting" if time.monotonic() <= deadline
                                   else f"the mock process did not start within {self._timeout:g} s")
        kind, ports = parent.recv()
        if kind != "ready":
            self.stop()
            raise RuntimeError(f"the mock process failed to start: {ports}")
        self.ports = ports
        return self

    def __enter__(self) -> MockProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _call(self, cmd: str, *args: Any) -> Any:
        assert self._conn is not None
        self._conn.send((cmd, args))
        if not self._conn.poll(10.0):
            raise RuntimeError(f"mock process: no answer to {cmd}")
        kind, value = self._conn.recv()
        if kind == "error":
            raise RuntimeError(f"mock process: {cmd}: {value}")
        return value

    def listen_port(self, i: int) -> int | None:
        return self.ports[i][0]

    def send_port(self, i: int) -> int | None:
        return self.ports[i][1]

    def tcp_port(self, i: int) -> int | None:
        return self.ports[i][2]

    def truth(self) -> Truth:
        """A consistent snapshot of (t, positions, velocities) from the child's last physics step."""
        assert self._shm is not None
        n = self.count
        view = np.ndarray((2 + 6 * n,), dtype=np.float64, buffer=self._shm.buf)
        for _ in range(1000):
            s1 = view[0]
            data = view.copy()
            if s1 == data[0] == view[0] and int(s1) % 2 == 0:
                P: NDArray[np.float64] = data[2 : 2 + 3 * n].reshape(n, 3)
                V: NDArray[np.float64] = data[2 + 3 * n :].reshape(n, 3)
                return Truth(float(data[1]), P, V, np.zeros((n, 3)))
            time.sleep(0)
        raise RuntimeError("mock process: could not read a consistent ground truth")

    def silence(self, i: int | None = None) -> None:
        self._call("silence", i)

    def kill(self, i: int | None = None) -> None:
        self._call("kill", i)

    def resume(self, i: int | None = None) -> None:
        self._call("resume", i)

    def vehicle_status(self, i: int) -> dict[str, Any]:
        return self._call("status", i)

    def stop(self) -> None:
        if self._conn is not None and self._proc is not None and self._proc.is_alive():
            try:
                self._conn.send(("stop", ()))
                if self._conn.poll(15.0):
                    kind, value = self._conn.recv()
                    if kind == "stopped":
                        self.final = value
            except (BrokenPipeError, EOFError, OSError):
                pass
        if self._proc is not None:
            self._proc.join(timeout=10.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=5.0)
            self._proc = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._shm is not None:
            self._shm.close()
            self._shm.unlink()
            self._shm = None
