"""MockSwarm: N mock vehicles in one process, one thread, physics vectorised over all of them.

One loop does everything: wait on every vehicle's sockets (``selectors``, epoll on Linux) until
the next physics step is due, handle what arrived, then advance the simulated clock in fixed
physics steps up to "now x speedup". Per controller tick there is one :meth:`ControlBank.command`
and per physics step one :meth:`VehicleDynamics.step` for the whole swarm (the mock's own
airframe model, :mod:`sitl_mock.dynamics`, with a response profile per vehicle:
:mod:`sitl_mock.response`); per-vehicle Python runs only for messages,
telemetry ticks and state-machine events. If the loop cannot keep up it advances at most
``MAX_BATCH`` of simulated time per iteration (so the sockets stay served), reports the lag,
and, ``MAX_LAG`` of wall time behind, lets simulated time slip (counted in ``slips``).

Use it in-process (tests) as a context manager, which runs the loop in a background thread::

    with MockSwarm(count=6, speedup=5.0) as swarm:
        port = swarm.send_port(0)   # connect a client with udpin:127.0.0.1:<port>
        ...
        truth = swarm.truth()       # ground-truth ENU positions/velocities, thread-safe

or drive it synchronously without a thread (deterministic, whatever the machine load) with
:meth:`MockSwarm.advance`. ``sitl-mock`` (:mod:`sitl_mock.cli`) runs :meth:`run_forever`.

Parts: construction helpers :mod:`sitl_mock.build`, sockets and link faults
:mod:`sitl_mock.transport`, snapshots :mod:`sitl_mock.status`; this module is the clock, the
loop and the public API.

Frames: the swarm's physics is in one ENU mission frame anchored at ``origin``; vehicle ``i``'s
local NED frame has its origin at its spawn point (its GPS_GLOBAL_ORIGIN). LOCAL_POSITION_NED is
``ned(P - spawn)``: the tangent planes at spawn points a few hundred metres apart differ by
micro-radians, which the mock neglects (the geodetic messages are exact).
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.disturbance import Disturbance
from gcs_ptpf.frames import Geodetic
from sitl_mock import telemetry as tm
from sitl_mock import wire
from sitl_mock.build import (
    DEFAULT_SPACING,
    IdealLimits,
    make_responses,
    make_swarm_disturbance,
    make_vehicle,
    per_vehicle,
    spawn_points,
    system_ids,
)
from sitl_mock.control import ControlBank, advance_yaw
from sitl_mock.dynamics import VehicleDynamics
from sitl_mock.faults import LinkFaults
from sitl_mock.mavdefs import GROUND_EPS
from sitl_mock.protocol import Endpoint
from sitl_mock.response import ResponseProfile
from sitl_mock.setpoints import Kin
from sitl_mock.status import Truth, VehicleStatus
from sitl_mock.transport import SwarmLinks
from sitl_mock.watch import WatchBank

log = logging.getLogger("sitl_mock")

#: PX4 SITL's default home (Zurich): the default geodetic origin of the mission frame.
PX4_SITL_ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
#: PX4 SITL offboard-link ports: vehicle i listens on 14580 + i and sends to 14540 + i.
PX4_LISTEN_BASE = 14580
PX4_SEND_BASE = 14540
#: ArduPilot SITL: instance i serves TCP on 5760 + 10 i.
ARDUPILOT_TCP_BASE = 5760
ARDUPILOT_TCP_STEP = 10

MAX_BATCH = 0.05  # s of simulated time per loop iteration at most
MAX_LAG = 0.5  # s of wall time: beyond this behind real time, simulated time slips (counted)

__all__ = [
    "ARDUPILOT_TCP_BASE", "ARDUPILOT_TCP_STEP", "DEFAULT_SPACING", "MAX_BATCH", "MAX_LAG",
    "PX4_LISTEN_BASE", "PX4_SEND_BASE", "PX4_SITL_ORIGIN", "IdealLimits", "MockSwarm", "Truth",
    "VehicleStatus", "make_vehicle",
]


class MockSwarm:
    """N MAVLink mock vehicles on loopback, with vectorised physics and a ground-truth API.

    Ports: with ``base_listen_port``/``base_send_port`` None (the default for the API) free
    ranges are picked; the CLI uses PX4 SITL's 14580/14540. ``transport`` is ``udp``, ``tcp`` or
    ``both``; TCP servers listen on ``base_tcp_port + tcp_step * i``. Per-vehicle options
    (``autopilot``, ``loss``, ``latency_ms``, ``jitter_ms``) take a value or a sequence.
    System ids: ``sysids``, else ``1 + (sysid_base - 1 + i) % 255`` (unique per link: every
    vehicle has its own, so they repeat past 255 vehicles).
    """

    def __init__(
        self,
        count: int | None = None,
        *,
        spawn: ArrayLike | None = None,
        origin: Geodetic | None = None,
        sysids: Sequence[int] | None = None,
        sysid_base: int = 1,
        autopilot: str | Sequence[str] = "px4",
        transport: str = "udp",
        bind: str = "127.0.0.1",
        target_host: str = "127.0.0.1",
        base_listen_port: int | None = None,
        base_send_port: int | None = None,
        base_tcp_port: int | None = None,
        tcp_step: int = ARDUPILOT_TCP_STEP,
        speedup: float = 1.0,
        physics_rate: float = 1000.0,
        telemetry_rate: float = 50.0,
        stream_rates: dict[int, float] | None = None,
        supervisor_rate: float = 100.0,
        plant: Any = None,
        response: str | Path | ResponseProfile | Sequence[Any] | None = None,
        disturbance: str | Disturbance | None = None,
        disturbance_params: dict[str, Any] | None = None,
        loss: float | Sequence[float] = 0.0,
        latency_ms: float | Sequence[float] = 0.0,
        jitter_ms: float | Sequence[float] = 0.0,
        seed: int | None = 0,
        params: dict[str, float] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        if not physics_rate > 0:
            raise ValueError("physics_rate must be > 0")
        if transport not in ("udp", "tcp", "both"):
            raise ValueError(f"transport must be 'udp', 'tcp' or 'both', got {transport!r}")
        self.spawn = spawn_points(count, spawn)
        n = self.count = self.spawn.shape[0]
        self.origin = origin or PX4_SITL_ORIGIN
        self.sysids = system_ids(n, sysids, sysid_base)
        self.dialects = per_vehicle(autopilot, n, "autopilot")
        self.speedup = float(speedup)
        self.physics_rate = float(physics_rate)
        self.h = 1.0 / self.physics_rate
        self.supervisor_dt = 1.0 / supervisor_rate
        self._init_physics(plant, response, disturbance, disturbance_params or {}, seed)
        self._init_vehicles(params)
        self._init_telemetry(telemetry_rate, stream_rates)
        faults = [LinkFaults(float(lo), float(la) * 1e-3, float(ji) * 1e-3) for lo, la, ji in zip(
            per_vehicle(loss, n, "loss"), per_vehicle(latency_ms, n, "latency_ms"),
            per_vehicle(jitter_ms, n, "jitter_ms"), strict=True)]
        self.links = SwarmLinks(n, faults, transport=transport, bind=bind,
                                target_host=target_host, tcp_step=tcp_step, seed=seed,
                                signing_key=signing_key, clock=lambda: self.t)
        self._init_endpoints(signing_key)
        self.links.open(base_listen_port, base_send_port, base_tcp_port)
        self._init_clock()

    # --- construction (one concern each) ------------------------------------------------------

    def _init_physics(self, plant: Any, response: Any, disturbance: Any,
                      disturbance_params: dict[str, Any], seed: int | None) -> None:
        """Response profiles, wind, the airframes and the onboard controllers."""
        n = self.count
        # ``plant``: any object with a_max and lag (a gcs_ptpf.plant.PlantParams, a mission's
        # plant, IdealLimits); only the ideal response profile uses them.
        pp: Any = plant if plant is not None else IdealLimits()
        if dataclasses.is_dataclass(pp) and not isinstance(pp, type) and hasattr(pp, "ground"):
            pp = dataclasses.replace(pp, ground=True)  # the mock always has a ground
        self.plant_params = pp
        self.responses = make_responses(response, self.dialects, float(pp.a_max), float(pp.lag))
        self.disturbance = make_swarm_disturbance(disturbance, n, disturbance_params, seed)
        # The vehicles' airframes (the mock's own model; named ``plant`` for old callers).
        self.dynamics = VehicleDynamics(self.spawn.copy(), None, self.responses,
                                        self.disturbance, self.physics_rate, ground=True)
        self.plant = self.dynamics
        self.ctl = ControlBank(n, brake_accel=float(pp.a_max))
        for prof in {id(r): r for r in self.responses}.values():
            self.ctl.configure(prof, [i for i, r in enumerate(self.responses) if r is prof])
        self.dynamics.armed_t = self.ctl.armed_t  # shared: arming starts the spool-up
        # One controller rate for the swarm: the fastest any profile asks (0 = every step).
        rates = [r.ctrl_rate if r.ctrl_rate > 0 else self.physics_rate for r in self.responses]
        self._ctrl_every = max(1, round(self.physics_rate / max(rates)))
        self._ctrl_dt = self._ctrl_every * self.h
        self._u = np.zeros((n, 3))

    def _init_vehicles(self, params: dict[str, float] | None) -> None:
        """The state machines (one per vehicle) and their parameters."""
        self.watch = WatchBank(self.count)
        self.vehicles = [
            make_vehicle(d, i, s, self.spawn[i], self.ctl, self.watch, self.origin)
            for i, (d, s) in enumerate(zip(self.dialects, self.sysids, strict=True))
        ]
        for v in self.vehicles:
            for name, value in (params or {}).items():
                if name in v.params:
                    v.params.set(name, value)

    def _init_telemetry(self, telemetry_rate: float, stream_rates: dict[int, float] | None) -> None:
        """Framers (ids, sequence numbers), stream schedule and encoders."""
        self.framers = [wire.Framer(s) for s in self.sysids]
        rates = dict(tm.DEFAULT_RATES)
        rates[tm.LOCAL_POSITION_NED] = telemetry_rate
        if stream_rates:
            rates.update(stream_rates)
        self.streams = tm.StreamTable(self.count, rates)
        self.encoder = tm.TelemetryEncoder(self.vehicles, self.framers, self.origin)

    def _init_endpoints(self, signing_key: bytes | None) -> None:
        """One MAVLink endpoint per vehicle, sending through the links."""
        lk = self.links
        self.endpoints = [
            Endpoint(i, self.vehicles[i], self.framers[i], self.encoder, self.streams,
                     lk.counters[i], lk.send, self._kin, self._state, self._reboot_later)
            for i in range(self.count)
        ]
        for ep in self.endpoints:
            ep.set_signing(signing_key)
        lk.endpoints = self.endpoints
        lk.on_tcp_client = lambda i: lk.transmit(i, self.encoder.heartbeat(i))
        # Shared with the links (tests and the status line read them here).
        self.counters = lk.counters
        self.faults = lk.faults
        self.signers = lk.signers

    def _init_clock(self) -> None:
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._steps = 0
        self.t = 0.0
        self._next_supervise = 0.0
        self._wall0 = time.perf_counter()
        self._sim0 = 0.0
        self.lag = 0.0
        self.max_lag = 0.0
        self.slips = 0
        self._reboots: list[int] = []
        self.on_behind: Callable[[float], None] | None = None

    @classmethod
    def from_mission(cls, mission: Any, **overrides: Any) -> Self:
        """A swarm for a mission (``gcs_ptpf.mission.Mission``): its vehicle count, spawn
        points, system ids, geodetic origin, plant limits, disturbance and per-vehicle
        autopilot (``auto`` means PX4). Keyword arguments override any of these."""
        vs = mission.vehicles
        specs = getattr(vs, "specs", ())
        dialects = [s.autopilot if s.autopilot in ("px4", "ardupilot") else "px4" for s in specs]
        kwargs: dict[str, Any] = {
            "spawn": np.asarray(vs.spawn, dtype=float),
            "sysids": list(vs.sysids),
            "origin": mission.origin,
            "plant": vs.plant,
            "disturbance": mission.make_disturbance(),
        }
        if dialects:
            kwargs["autopilot"] = dialects
        kwargs.update(overrides)
        return cls(**kwargs)

    # --- public: ports and lifecycle ----------------------------------------------------------

    @property
    def transport(self) -> str:
        return self.links.transport

    @property
    def bind(self) -> str:
        return self.links.bind

    @property
    def target_host(self) -> str:
        return self.links.target_host

    @property
    def tcp_step(self) -> int:
        return self.links.tcp_step

    def listen_port(self, i: int) -> int:
        """UDP port vehicle ``i`` listens on (a ground station sends here)."""
        p = self.links.listen_ports[i]
        if p is None:
            raise ValueError("this swarm has no UDP transport")
        return p

    def send_port(self, i: int) -> int:
        """UDP port vehicle ``i`` sends telemetry to (a ground station binds it: udpin)."""
        p = self.links.send_ports[i]
        if p is None:
            raise ValueError("this swarm has no UDP transport")
        return p

    def tcp_port(self, i: int) -> int:
        """TCP port vehicle ``i`` serves (ArduPilot SITL style)."""
        p = self.links.tcp_ports[i]
        if p is None:
            raise ValueError("this swarm has no TCP transport")
        return p

    def endpoints_table(self) -> list[dict[str, Any]]:
        """Every vehicle's link: index, sysid, autopilot and its ports (None: not served)."""
        lk = self.links
        return [{"index": i, "sysid": self.sysids[i], "autopilot": self.dialects[i],
                 "listen_port": lk.listen_ports[i], "send_port": lk.send_ports[i],
                 "tcp_port": lk.tcp_ports[i]} for i in range(self.count)]

    def start(self) -> MockSwarm:
        """Run the loop in a background thread (real time x speedup) until :meth:`stop`."""
        if self._thread is not None:
            return self
        self._stop.clear()
        self._reanchor()
        self._thread = threading.Thread(target=self._run, name="sitl-mock", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop and close every socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None
        self.close()

    def close(self) -> None:
        with self._lock:
            self.links.close()

    def __enter__(self) -> MockSwarm:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(
        self, until: Callable[[], bool] | None = None, freeze_gc: bool = False
    ) -> None:
        """Run the loop in the calling thread until :meth:`stop` (or ``until()`` is true).

        ``freeze_gc``: move every object alive now out of the cyclic garbage collector's reach
        (``gc.freeze``). A full collection over a large swarm's objects takes tens of ms per
        hundred vehicles and stalls the loop; a process that only runs the swarm (``sitl-mock``)
        should freeze. Process-wide, so off by default for in-process use.
        """
        if freeze_gc:
            gc.collect()
            gc.freeze()
        self._stop.clear()
        self._reanchor()
        self._run(until)

    def advance(self, seconds: float) -> None:
        """Advance simulated time by ``seconds`` in this thread, as fast as possible.

        Sockets are polled between physics steps, so clients in other threads or processes are
        served; nothing depends on the wall clock. Not allowed while :meth:`start` is running.
        """
        if self._thread is not None:
            raise RuntimeError("advance() is for a swarm that was not start()ed")
        end = self._steps + max(0, round(seconds * self.physics_rate))
        with self._lock:
            while self._steps < end:
                self._poll_io(0.0)
                batch = min(end - self._steps, max(1, round(0.002 * self.physics_rate)))
                for _ in range(batch):
                    self._step()
            self._poll_io(0.0)
            self._reanchor()

    # --- public: ground truth and status ------------------------------------------------------

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the swarm started."""
        return self.t

    def truth(self) -> Truth:
        """Ground-truth positions, velocities and applied accelerations (ENU), thread-safe."""
        with self._lock:
            p = self.plant
            return Truth(self.t, p.P.copy(), p.Q.copy(), p.A.copy())

    def vehicle(self, i: int) -> VehicleStatus:
        """A snapshot of vehicle ``i`` (mode, armed, position, counters, ports ...)."""
        with self._lock:
            v = self.vehicles[i]
            f = self.faults[i]
            lk = self.links
            pos = self.plant.P[i].copy()
            return VehicleStatus(
                index=i, sysid=v.sysid, autopilot=v.dialect, mode=v.mode,
                custom_mode=v.custom_mode(), armed=v.armed, behaviour=v.behaviour,
                phase=v.phase, landed_state=v.landed_state(), position=pos,
                velocity=self.plant.Q[i].copy(), local_position=v.local_from_world(pos),
                spawn=v.spawn.copy(), origin=self.encoder.spawn_geo[i], home=v.home.copy(),
                setpoint_age=self.t - v.last_sp_t, silenced=f.silenced, killed=f.killed,
                listen_port=lk.listen_ports[i], send_port=lk.send_ports[i],
                tcp_port=lk.tcp_ports[i], link=self.counters[i].as_dict(),
                setpoints=dict(v.counters.setpoints), failsafes=v.counters.failsafes,
                commands_unsupported=v.counters.commands_unsupported,
            )

    def status_line(self, i: int) -> str:
        return self.vehicle(i).line()

    def status_lines(self) -> list[str]:
        with self._lock:
            head = (f"t_sim {self.t:9.3f}s  lag {self.lag * 1e3:6.1f} ms  "
                    f"max lag {self.max_lag * 1e3:6.1f} ms  slips {self.slips}")
            return [head] + [self.status_line(i) for i in range(self.count)]

    # --- public: faults and parameters --------------------------------------------------------

    def _indices(self, i: int | None) -> range | list[int]:
        return range(self.count) if i is None else [i]

    def set_faults(
        self, i: int | None = None, *, loss: float | None = None,
        latency_ms: float | None = None, jitter_ms: float | None = None,
    ) -> None:
        """Change loss/latency/jitter of vehicle ``i`` (None: all vehicles)."""
        with self._lock:
            for k in self._indices(i):
                f = self.faults[k]
                self.faults[k] = LinkFaults(
                    f.loss if loss is None else loss,
                    f.latency if latency_ms is None else latency_ms * 1e-3,
                    f.jitter if jitter_ms is None else jitter_ms * 1e-3,
                    f.silenced, f.killed,
                )

    def silence(self, i: int | None = None) -> None:
        """Vehicle ``i``'s radio goes dead both ways; it keeps flying (and will failsafe)."""
        with self._lock:
            for k in self._indices(i):
                self.faults[k].silenced = True

    def kill(self, i: int | None = None) -> None:
        """Vehicle ``i``'s autopilot dies: sockets closed, motors stopped (it falls)."""
        with self._lock:
            for k in self._indices(i):
                if self.faults[k].killed:
                    continue
                self.faults[k].killed = True
                v = self.vehicles[k]
                v.armed = False
                self.ctl.set_idle(k)
                self.watch.wake[k] = np.inf
                self.watch.timeout_active[k] = False
                self.links.close_sockets(k)

    def resume(self, i: int | None = None) -> None:
        """Undo :meth:`silence`; a killed vehicle reboots (disarmed, time_boot_ms from 0)."""
        with self._lock:
            for k in self._indices(i):
                f = self.faults[k]
                f.silenced = False
                if f.killed:
                    f.killed = False
                    self.links.reopen_sockets(k)
                    self._reboot(k)

    def set_param(self, i: int | None, name: str, value: float) -> None:
        """Set a vehicle parameter as a PARAM_SET would (KeyError if unknown)."""
        with self._lock:
            for k in self._indices(i):
                if not self.vehicles[k].params.set(name, value):
                    raise KeyError(f"vehicle {k} has no parameter {name!r} (or value is NaN)")

    # --- the loop -----------------------------------------------------------------------------

    def _reanchor(self) -> None:
        self._wall0 = time.perf_counter()
        self._sim0 = self.t

    def _run(self, until: Callable[[], bool] | None = None) -> None:
        try:
            while not self._stop.is_set():
                if until is not None and until():
                    break
                with self._lock:
                    self._step_to_now()
                    wait = self._wait_time()
                self._poll_io(wait)
        except Exception:  # pragma: no cover - a bug must be visible, not a silent dead thread
            log.exception("sitl-mock loop crashed")
            raise

    def _wait_time(self) -> float:
        due = min(self.t + self.h, self.links.delayed.next_due())
        return max(0.0, min(0.05, (due - self._sim0) / self.speedup
                            - (time.perf_counter() - self._wall0)))

    def _step_to_now(self) -> None:
        target = self._sim0 + (time.perf_counter() - self._wall0) * self.speedup
        n = math.floor((target - self.t) * self.physics_rate + 1e-9)
        limit = max(1, round(MAX_BATCH * self.physics_rate))
        for _ in range(min(n, limit)):
            self._step()
        self.lag = max(0.0, target - self.t)
        if self.lag > self.max_lag:
            self.max_lag = self.lag
        if self.lag > MAX_LAG * max(1.0, self.speedup):
            self.slips += 1
            if self.on_behind is not None:
                self.on_behind(self.lag)
            log.warning("sitl-mock is %.0f ms behind real time x %.3g; slipping",
                        self.lag * 1e3, self.speedup)
            self._reanchor()

    def _step(self) -> None:
        t = self.t
        if t >= self._next_supervise - 1e-12:
            self._supervise(t)
            self._next_supervise += self.supervisor_dt
        if self.streams.next_time() <= t:
            self._telemetry(t)
        delayed = self.links.delayed
        if len(delayed) and delayed.next_due() <= t:
            self.links.pump_delayed(t)
        if self._reboots:
            for k in self._reboots:
                self._reboot(k)
            self._reboots.clear()
        p = self.dynamics
        if self._steps % self._ctrl_every == 0:
            self._u = self.ctl.command(p.P, p.Q, p.accel, self._ctrl_dt, p.P[:, 2] <= GROUND_EPS)
        p.step(self._u, t, self.h, idle=self.ctl.idle)
        self._steps += 1
        self.t = self._steps * self.h

    def _supervise(self, t: float) -> None:
        advance_yaw(self.ctl, self.supervisor_dt)
        on_ground = self.plant.P[:, 2] <= GROUND_EPS
        for i in self.watch.due(t, on_ground).tolist():
            if self.faults[i].killed:
                self.watch.on_ground[i] = on_ground[i]
                continue
            self.vehicles[i].supervise(t, self._kin(i))
            self.endpoints[i].flush_events(t)

    def _telemetry(self, t: float) -> None:
        p = self.plant
        ctl = self.ctl
        send_many = self.links.send_many
        for msgid, idx in self.streams.due(t):
            send_many(*self.encoder.encode_batch(msgid, idx, t, p.P, p.Q, p.A, ctl.yaw,
                                                 ctl.yaw_rate))

    def _kin(self, i: int) -> Kin:
        p = self.plant
        return Kin(p.P[i].copy(), p.Q[i].copy(), bool(p.P[i, 2] <= GROUND_EPS),
                   float(self.ctl.yaw[i]))

    def _state(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        p = self.plant
        return p.P, p.Q, p.A, self.ctl.yaw, self.ctl.yaw_rate

    # --- kill / reboot ------------------------------------------------------------------------

    def _send(self, i: int, buf: bytes) -> None:
        self.links.send(i, buf)

    def _reboot_later(self, i: int) -> None:
        # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: ack first, reboot on the next physics step.
        self._reboots.append(i)

    def _reboot(self, i: int) -> None:
        v = self.vehicles[i]
        v.boot(self.t, on_ground=bool(self.plant.P[i, 2] <= GROUND_EPS))
        v.armed = False  # a reboot never starts in the air armed
        self.ctl.set_idle(i)
        self.framers[i].mav.seq = 0
        self.endpoints[i].flush_events(self.t)

    def _poll_io(self, timeout: float) -> None:
        events = self.links.select(timeout)
        if not events:
            return
        with self._lock:
            self.links.handle(events)
