"""One vehicle's live loop in a distributed swarm: :class:`LiveRunner` with the agent's law.

The runner flies a one-vehicle view of the mission (:func:`single_vehicle_mission`: link,
frames, handshake, supervision, tlog, setpoint shaping and metrics are the central loop's, for
this vehicle) with :class:`~gcs_ptpf.agent.stepper.DistributedLaw` as its law
(:meth:`make_law`) and the swarm's agreed start as mission time 0 (:meth:`mission_start`).

The start: every agent, once its vehicle is ready, publishes "ready at clock c_i" and holds its
vehicle (the handshake's zero setpoints) until it has heard every agent's word; the mission then
starts at ``max_i c_i + distributed.start_margin`` (the same number everywhere, whatever the
order of arrival). An agent that starts after that (a restart) hears the start, which every
agent re-publishes every second, and joins at the current tick. ``--start-at`` skips the
agreement. The clock is the vehicles' (``--clock vehicle``, a mock swarm's shared simulated
time) or Unix time (:class:`EpochClock`, NTP-synchronised machines).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs_ptpf.agent.record import TickRecord
from gcs_ptpf.agent.stepper import DistributedLaw, Keys
from gcs_ptpf.agent.transport import Bus
from gcs_ptpf.agent.wire import encode_clock
from gcs_ptpf.core.law import AgentLaw
from gcs_ptpf.core.topology import Graph
from gcs_ptpf.errors import StartupError
from gcs_ptpf.live.clock import WallClock
from gcs_ptpf.live.runner import LiveRunner, RunOptions
from gcs_ptpf.mavlink.link import VehicleLink
from gcs_ptpf.mission import Mission

#: wall s between two "ready" publications while the swarm agrees on its start
READY_EVERY = 0.5


class EpochClock(WallClock):
    """Mission clock = Unix time x ``speedup``: the same on every NTP-synchronised machine."""

    def now(self) -> float:
        return time.time() * self.speedup

    def wall_at(self, t: float) -> float:
        return time.monotonic() + (t - self.now()) / self.speedup


def single_vehicle_mission(mission: Mission, index: int) -> Mission:
    """The mission as one agent's live loop sees its own vehicle: vehicle ``index`` alone (its
    spec, response, offset), pinned in a one-vehicle graph (the runner's warm-up and metrics
    need a valid law config; the agent's law is built from the whole mission)."""
    vs = mission.vehicles
    resp = (vs.response[index % len(vs.response)],) if vs.response is not None else None
    vehicles = replace(vs, specs=(vs.specs[index],), response=resp)
    law = mission.law
    one = Graph(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.ones(1))
    law1 = replace(law, graph=one, delta=law.delta[index : index + 1].copy(),
                   gamma=law.gamma[index : index + 1].copy(), groups=None)
    return replace(mission, vehicles=vehicles, law=law1, spray=None)


class AgentRunner(LiveRunner):
    """Fly vehicle ``index`` (0-based) of ``mission`` over ``link``, its law on ``bus``."""

    def __init__(self, mission: Mission, index: int, link: VehicleLink, bus: Bus,
                 options: RunOptions, writer: Any = None, start_at: float | None = None,
                 record: Path | None = None) -> None:
        super().__init__(single_vehicle_mission(mission, index), [link], options, writer)
        if self.opt.clock == "wall":
            self.clock = EpochClock(self.opt.speedup)
        self.full, self.index, self.bus, self.start_at = mission, index, bus, start_at
        self.number = mission.vehicles.specs[index].number
        spec = mission.distributed
        self.keys = Keys(spec.prefix, mission.name)
        self.stepper = DistributedLaw(mission.law, index, bus, self.keys, spec, self.h,
                                      self.opt.speedup, event=self._law_event)
        self.start_clock: float | None = None
        self.flight_cpu: tuple[float, float] | None = None  # (CPU s, wall s) of fly()
        self.record = (TickRecord(record, self.number, mission.obstacles.count, self.h)
                       if record is not None else None)

    def _law_event(self, kind: str, neighbour: int | None = None, **info: Any) -> None:
        self.event(kind, None, **({"neighbour": neighbour} if neighbour else {}), **info)

    def event(self, kind: str, vehicle: int | None = None, **info: Any) -> None:
        # the one-vehicle view numbers its vehicle 1: report the mission's number
        super().event(kind, self.number if vehicle == 1 else vehicle, agent=self.number, **info)

    # --- the LiveRunner hooks -----------------------------------------------------------------

    def make_law(self) -> DistributedLaw:  # type: ignore[override]
        # the envelope as the start-up check left it (a widened rho0), the graph the mission's
        a = self.stepper.agent
        a.config = replace(a.config, position_envelope=self.mission.law.position_envelope)
        return self.stepper

    def check_initial(self) -> None:
        with self.stepper.inbox.cv:
            started = self.stepper.inbox.go
        if started is not None and self.clock.now() > started:
            # a (re)join mid-mission: |e(0)| < rho0 is about the start, long past
            self.event("initial_check_skipped", started=round(started, 3))
            return
        super().check_initial()

    def fly(self) -> Any:
        # this process's CPU over the flight alone (the benchmark's per-agent cost)
        c0, w0 = time.process_time(), time.monotonic()
        try:
            return super().fly()
        finally:
            self.flight_cpu = (time.process_time() - c0, time.monotonic() - w0)

    def warm_up(self) -> None:
        # the agent's own kernels (one-agent filter advance and command) before take-off too:
        # their first call loads them from numba's cache, which must not stall tick 1
        scratch = AgentLaw(self.full.law, self.index)
        msg = scratch.start(0.0)
        P, Q, _age = self.states()
        scratch.step(self.h, P[0], Q[0], dict.fromkeys(scratch.weights, msg))
        super().warm_up()

    def mission_start(self) -> float:
        go = self.start_at if self.start_at is not None else self._agree_start()
        self.start_clock = go
        self.stepper.start_clock = go
        self.bus.put(self.keys.of(self.index, "go"), encode_clock("go", self.index, go, time.time()))
        if self.clock.now() - go <= self.full.distributed.loss_timeout:
            self.stepper.prime()  # on time: tick 0 from the mission's start (else a late join)
        self._hold_until(go - self.h)
        return go

    def _agree_start(self) -> float:
        inbox, n = self.stepper.inbox, self.full.vehicles.count
        mine = self.clock.now()
        with inbox.cv:
            inbox.ready.setdefault(self.index, mine)
            mine = inbox.ready[self.index]
        deadline = time.monotonic() + self.opt.startup_timeout
        last = -math.inf
        while not self.stopped():
            now = time.monotonic()
            if now - last >= READY_EVERY:
                last = now
                self.bus.put(self.keys.of(self.index, "ready"),
                             encode_clock("ready", self.index, mine, time.time()))
            with inbox.cv:
                go, ready = inbox.go, dict(inbox.ready)
            if go is not None:
                return go
            if len(ready) == n:
                return max(ready.values()) + self.full.distributed.start_margin
            if now > deadline:
                missing = sorted(set(range(n)) - set(ready))
                raise StartupError(
                    f"no agreed start after {self.opt.startup_timeout:g} s: no word from the agents "
                    f"of vehicle(s) {', '.join(str(self.full.vehicles.specs[j].number) for j in missing)} "
                    f"on {self.keys.every('ready')} (are they running, on the same zenoh network?)")
            self._hold_step()
        return self.clock.now()

    def _hold_until(self, clock: float) -> None:
        while not self.stopped() and self.clock.now() < clock:
            self._hold_step()

    def _hold_step(self) -> None:
        """One tick period of holding: the handshake's zero setpoints, the links served."""
        for s in self.sessions:
            if s.streams and self.health[0].active:
                s.link.send_accel_setpoint(0, (0.0, 0.0, 0.0))
            s.advance(time.monotonic(), self.clock.now())
        self.pump(self.h / self.opt.speedup)

    def _dispatch(self, law: Any, t: float, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        res = super()._dispatch(law, t, *args, **kwargs)
        if self.record is not None:
            out, P, Q, _used, _arr = res
            m = self.full.obstacles.count
            msg = self.stepper.agent.message
            self.record.add(tick=round(t / self.h), t=t, clock=self.clock.now(),
                            active=float(self._active[0]), P=P, Q=Q, q1=out.q1, q2=out.q2,
                            v=out.terms.v, u=out.u, u_avoid=out.u_avoid, rho1=out.rho1,
                            rho2=out.rho2, saturated=out.saturated, nonfinite=out.nonfinite,
                            raw_norm=out.raw_norm, F=msg.data if msg is not None else np.zeros(12),
                            exact=float(self.stepper.last_exact),
                            avoid_active=out.avoid_active[0, :m])
        return res

    def close(self) -> None:
        if self.record is not None:
            self.record.close()
