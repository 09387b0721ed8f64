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

Frames: the swarm's physics is in one ENU mission frame anchored at ``origin``; vehicle ``i``'s
local NED frame has its origin at its spawn point (its GPS_GLOBAL_ORIGIN). LOCAL_POSITION_NED is
``ned(P - spawn)``: the tangent planes at spawn points a few hundred metres apart differ by
micro-radians, which the mock neglects (the geodetic messages are exact).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.disturbance import Disturbance, make_disturbance
from gcs_ptpf.frames import Geodetic
from sitl_mock import telemetry as tm
from sitl_mock import wire
from sitl_mock.control import ControlBank, advance_yaw
from sitl_mock.dynamics import VehicleDynamics
from sitl_mock.faults import DelayLine, FaultInjector, LinkFaults
from sitl_mock.links import FrameSigner, LinkCounters, TcpServer, UdpEndpoint, free_port_base
from sitl_mock.protocol import Endpoint
from sitl_mock.response import ResponseProfile, default_profile_name, load_profile
from sitl_mock.vehicle import GROUND_EPS, Kin, MockVehicle, WatchBank

log = logging.getLogger("sitl_mock")


def _teardown() -> contextlib.suppress:
    """Socket teardown may race a closed selector or socket: ignore exactly those errors."""
    return contextlib.suppress(KeyError, ValueError, OSError)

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
DEFAULT_SPACING = 3.0  # m between default spawn points, along east


@dataclass(frozen=True)
class Truth:
    """A consistent snapshot of the swarm's ground truth (ENU mission frame)."""

    t: float
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64]  # applied by the airframe (thrust - g), no drag/disturbance


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot of one vehicle, for tests and the status line."""

    index: int
    sysid: int
    autopilot: str
    mode: str
    custom_mode: int
    armed: bool
    behaviour: str
    phase: str
    landed_state: int
    position: NDArray[np.float64]  # ENU mission frame
    velocity: NDArray[np.float64]
    local_position: tuple[float, float, float]  # own local NED
    spawn: NDArray[np.float64]
    origin: Geodetic  # its GPS_GLOBAL_ORIGIN
    home: NDArray[np.float64]
    setpoint_age: float  # s since the last valid setpoint (inf: never)
    silenced: bool
    killed: bool
    listen_port: int | None
    send_port: int | None
    tcp_port: int | None
    link: dict[str, int]
    setpoints: dict[str, int]
    failsafes: int
    commands_unsupported: int

    @property
    def setpoints_accepted(self) -> int:
        return self.setpoints.get("accepted", 0)

    @property
    def setpoints_refused(self) -> int:
        return sum(v for k, v in self.setpoints.items() if k != "accepted")


@dataclass(frozen=True)
class IdealLimits:
    """The ideal response's limits when no plant is given: a_max 10 m/s^2, no lag."""

    a_max: float = 10.0
    lag: float = 0.0
    ground: bool = True


def _per_vehicle(value: Any, count: int, name: str) -> list[Any]:
    if isinstance(value, str | Path) or not isinstance(value, Sequence | np.ndarray):
        return [value] * count
    values = list(value)
    if len(values) != count:
        raise ValueError(f"{name}: expected {count} values (one per vehicle), got {len(values)}")
    return values


def make_vehicle(
    dialect: str, index: int, sysid: int, spawn: NDArray[np.float64], ctl: ControlBank,
    watch: WatchBank, origin: Geodetic,
) -> MockVehicle:
    """A vehicle speaking ``dialect``: ``px4`` or ``ardupilot`` (ArduCopter)."""
    if dialect == "px4":
        return MockVehicle(index, sysid, spawn, ctl, watch, origin)
    if dialect == "ardupilot":
        from sitl_mock.ardupilot import ArduCopterVehicle

        return ArduCopterVehicle(index, sysid, spawn, ctl, watch, origin)
    raise ValueError(f"unknown autopilot {dialect!r}: expected 'px4' or 'ardupilot'")


class MockSwarm:
    """N MAVLink mock vehicles on loopback, with vectorised physics and a ground-truth API.

    Ports: with ``base_listen_port``/``base_send_port`` None (the default for the API) free
    ranges are picked; the CLI uses PX4 SITL's 14580/14540. ``transport`` is ``udp``, ``tcp`` or
    ``both``; TCP servers listen on ``base_tcp_port + tcp_step * i``. Per-vehicle options
    (``autopilot``, ``loss``, ``latency_ms``, ``jitter_ms``) take a value or a sequence.
    """

    def __init__(
        self,
        count: int | None = None,
        *,
        spawn: ArrayLike | None = None,
        origin: Geodetic | None = None,
        sysids: Sequence[int] | None = None,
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
        if spawn is not None:
            spawn_arr = np.asarray(spawn, dtype=float).reshape(-1, 3)
            if count is not None and count != spawn_arr.shape[0]:
                raise ValueError(f"count={count} but {spawn_arr.shape[0]} spawn points")
        else:
            n = 1 if count is None else int(count)
            spawn_arr = np.zeros((n, 3))
            spawn_arr[:, 0] = DEFAULT_SPACING * np.arange(n)
        n = spawn_arr.shape[0]
        if n < 1:
            raise ValueError("a swarm needs at least one vehicle")
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        if not physics_rate > 0:
            raise ValueError("physics_rate must be > 0")
        if transport not in ("udp", "tcp", "both"):
            raise ValueError(f"transport must be 'udp', 'tcp' or 'both', got {transport!r}")
        spawn_arr[:, 2] = np.maximum(spawn_arr[:, 2], 0.0)  # nothing starts below the ground
        self.count = n
        self.spawn = spawn_arr
        self.origin = origin or PX4_SITL_ORIGIN
        # MAVLink system ids are 8 bit: past 255 vehicles they repeat. Every vehicle has its own
        # port, so a ground station tells them apart by link, as it would SITL instances.
        self.sysids = (list(sysids) if sysids is not None
                       else [1 + i % 255 for i in range(n)])
        if len(self.sysids) != n or not all(1 <= s <= 255 for s in self.sysids):
            raise ValueError("sysids: one id in 1..255 per vehicle")
        self.dialects = _per_vehicle(autopilot, n, "autopilot")
        self.speedup = float(speedup)
        self.physics_rate = float(physics_rate)
        self.h = 1.0 / self.physics_rate
        self.supervisor_dt = 1.0 / supervisor_rate
        # ``plant``: any object with a_max and lag (a gcs_ptpf.plant.PlantParams, a mission's
        # plant, IdealLimits); only the ideal response profile uses them.
        pp = plant if plant is not None else IdealLimits()
        if dataclasses.is_dataclass(pp) and hasattr(pp, "ground"):
            pp = dataclasses.replace(pp, ground=True)  # the mock always has a ground
        self.plant_params = pp
        self.responses = self._make_responses(response, float(pp.a_max), float(pp.lag))
        self.disturbance = self._make_disturbance(disturbance, disturbance_params or {}, seed)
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
        self.watch = WatchBank(n)
        self.vehicles = [
            make_vehicle(d, i, s, self.spawn[i], self.ctl, self.watch, self.origin)
            for i, (d, s) in enumerate(zip(self.dialects, self.sysids, strict=True))
        ]
        if params:
            for v in self.vehicles:
                for name, value in params.items():
                    if name in v.params:
                        v.params.set(name, value)
        self.framers = [wire.Framer(s) for s in self.sysids]
        rates = dict(tm.DEFAULT_RATES)
        rates[tm.LOCAL_POSITION_NED] = telemetry_rate
        if stream_rates:
            rates.update(stream_rates)
        self.streams = tm.StreamTable(n, rates)
        self.encoder = tm.TelemetryEncoder(self.vehicles, self.framers, self.origin)
        self.counters = [LinkCounters() for _ in range(n)]
        losses = _per_vehicle(loss, n, "loss")
        lat = _per_vehicle(latency_ms, n, "latency_ms")
        jit = _per_vehicle(jitter_ms, n, "jitter_ms")
        self.faults = [
            LinkFaults(float(losses[i]), float(lat[i]) * 1e-3, float(jit[i]) * 1e-3)
            for i in range(n)
        ]
        self.injector = FaultInjector(seed)
        self.delayed = DelayLine()
        self.endpoints = [
            Endpoint(i, self.vehicles[i], self.framers[i], self.encoder, self.streams,
                     self.counters[i], self._send, self._kin, self._state, self._reboot_later)
            for i in range(n)
        ]
        # MAVLink 2 signing (``--signing-key``): frames out signed, frames in verified.
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        self.signers = [FrameSigner(signing_key) for _ in range(n)] if signing_key else None
        for ep in self.endpoints:
            ep.set_signing(signing_key)
        # Transport.
        self.bind = bind
        self.target_host = target_host
        self.transport = transport
        self.tcp_step = tcp_step
        self._sel = selectors.DefaultSelector()
        self.udp: list[UdpEndpoint | None] = [None] * n
        self.tcp: list[TcpServer | None] = [None] * n
        self._listen_ports: list[int | None] = [None] * n
        self._send_ports: list[int | None] = [None] * n
        self._tcp_ports: list[int | None] = [None] * n
        self._open_transport(base_listen_port, base_send_port, base_tcp_port)
        # Clock and loop state.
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
    def from_mission(cls, mission: Any, **overrides: Any) -> MockSwarm:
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

    # --- construction helpers -----------------------------------------------------------------

    def _make_responses(self, response: Any, a_max: float, lag: float) -> list[ResponseProfile]:
        if response is None:
            specs: list[Any] = [default_profile_name(d) for d in self.dialects]
        else:
            specs = _per_vehicle(response, self.count, "response")
        cache: dict[str, ResponseProfile] = {}
        out = []
        for spec, dialect in zip(specs, self.dialects, strict=True):
            if spec is None:
                spec = default_profile_name(dialect)
            key = spec.name if isinstance(spec, ResponseProfile) else str(spec)
            prof = spec if isinstance(spec, ResponseProfile) else cache.get(key)
            if prof is None:
                prof = load_profile(spec)
            if prof.ideal:
                prof = prof.with_plant(a_max, lag)
            cache[key] = prof
            out.append(prof)
        return out

    def _make_disturbance(
        self, d: str | Disturbance | None, params: dict[str, Any], seed: int | None
    ) -> Disturbance | None:
        if d is None or d == "none":
            return None
        if isinstance(d, Disturbance):
            if type(d).__name__ == "NoDisturbance":
                return None
            if d.count != self.count:
                raise ValueError(f"disturbance has {d.count} vehicles, swarm has {self.count}")
            return d
        p = dict(params)
        if d == "gusts":
            p.setdefault("seed", 0 if seed is None else seed)
        return make_disturbance(d, self.count, **p)

    def _open_transport(
        self, base_listen: int | None, base_send: int | None, base_tcp: int | None
    ) -> None:
        n = self.count
        if self.transport in ("udp", "both"):
            if base_send is None:
                base_send = free_port_base(n, host=self.target_host)
            for attempt in range(20):
                base = base_listen
                if base is None:
                    avoid = set(range(base_send, base_send + n))
                    base = free_port_base(n, host=self.bind, avoid=avoid)
                opened: list[UdpEndpoint] = []
                try:
                    for i in range(n):
                        opened.append(UdpEndpoint(self.bind, base + i, self.target_host,
                                                  base_send + i))
                except OSError:
                    for u in opened:
                        u.close()
                    if base_listen is not None or attempt == 19:
                        raise
                    continue
                break
            for i, u in enumerate(opened):
                self.udp[i] = u
                self._listen_ports[i] = u.listen_port
                self._send_ports[i] = base_send + i
                self._sel.register(u.sock, selectors.EVENT_READ, ("udp", i))
        if self.transport in ("tcp", "both"):
            step = self.tcp_step
            if base_tcp is None:
                base_tcp = free_port_base(n, step=step, kind=socket.SOCK_STREAM, host=self.bind)
            for i in range(n):
                srv = TcpServer(self.bind, base_tcp + step * i)
                self.tcp[i] = srv
                self._tcp_ports[i] = srv.port
                self._sel.register(srv.sock, selectors.EVENT_READ, ("tcpl", i))

    # --- public: ports and lifecycle ----------------------------------------------------------

    def listen_port(self, i: int) -> int:
        """UDP port vehicle ``i`` listens on (a ground station sends here)."""
        p = self._listen_ports[i]
        if p is None:
            raise ValueError("this swarm has no UDP transport")
        return p

    def send_port(self, i: int) -> int:
        """UDP port vehicle ``i`` sends telemetry to (a ground station binds it: udpin)."""
        p = self._send_ports[i]
        if p is None:
            raise ValueError("this swarm has no UDP transport")
        return p

    def tcp_port(self, i: int) -> int:
        """TCP port vehicle ``i`` serves (ArduPilot SITL style)."""
        p = self._tcp_ports[i]
        if p is None:
            raise ValueError("this swarm has no TCP transport")
        return p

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
            for i in range(self.count):
                self._close_sockets(i)
            self._sel.close()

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
            pos = self.plant.P[i].copy()
            return VehicleStatus(
                index=i, sysid=v.sysid, autopilot=v.dialect, mode=v.mode,
                custom_mode=v.custom_mode(), armed=v.armed, behaviour=v.behaviour,
                phase=v.phase, landed_state=v.landed_state(), position=pos,
                velocity=self.plant.Q[i].copy(), local_position=v.local_from_world(pos),
                spawn=v.spawn.copy(), origin=self.encoder.spawn_geo[i], home=v.home.copy(),
                setpoint_age=self.t - v.last_sp_t, silenced=f.silenced, killed=f.killed,
                listen_port=self._listen_ports[i], send_port=self._send_ports[i],
                tcp_port=self._tcp_ports[i], link=self.counters[i].as_dict(),
                setpoints=dict(v.counters.setpoints), failsafes=v.counters.failsafes,
                commands_unsupported=v.counters.commands_unsupported,
            )

    def status_line(self, i: int) -> str:
        s = self.vehicle(i)
        x, y, z = s.local_position
        age = "never" if math.isinf(s.setpoint_age) else f"{s.setpoint_age:5.2f}s"
        flags = " SILENCED" if s.silenced else (" KILLED" if s.killed else "")
        lk = s.link
        return (
            f"[{i:3d}] sys {s.sysid:3d} {s.autopilot:9s} {s.mode:9s} "
            f"{'ARMED   ' if s.armed else 'disarmed'} NED ({x:8.2f},{y:8.2f},{z:8.2f}) "
            f"sp-age {age} rx {lk['rx_messages']} bad {lk['rx_bad']} unk {lk['rx_unknown']} "
            f"sp ok {s.setpoints_accepted} refused {s.setpoints_refused} "
            f"tx {lk['tx_messages']} lost {lk['tx_dropped_loss']}/{lk['rx_dropped_loss']}{flags}"
        )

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
                self._close_sockets(k)

    def resume(self, i: int | None = None) -> None:
        """Undo :meth:`silence`; a killed vehicle reboots (disarmed, time_boot_ms from 0)."""
        with self._lock:
            for k in self._indices(i):
                f = self.faults[k]
                f.silenced = False
                if f.killed:
                    f.killed = False
                    self._reopen_sockets(k)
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
        due = min(self.t + self.h, self.delayed.next_due())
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
        if len(self.delayed) and self.delayed.next_due() <= t:
            self._pump_delayed(t)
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
        for msgid, idx in self.streams.due(t):
            for i, buf in self.encoder.encode(msgid, idx, t, p.P, p.Q, p.A, ctl.yaw,
                                              ctl.yaw_rate):
                self._send(i, buf)

    def _kin(self, i: int) -> Kin:
        p = self.plant
        return Kin(p.P[i].copy(), p.Q[i].copy(), bool(p.P[i, 2] <= GROUND_EPS),
                   float(self.ctl.yaw[i]))

    def _state(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        p = self.plant
        return p.P, p.Q, p.A, self.ctl.yaw, self.ctl.yaw_rate

    # --- sending and receiving ----------------------------------------------------------------

    def _fate(self, i: int, way: str) -> float | None:
        """What the link faults do to one packet going ``way`` ("tx"/"rx") on vehicle ``i``'s
        link: None = dropped (and counted), 0 = now, > 0 = delayed by that many seconds."""
        f = self.faults[i]
        c = self.counters[i]
        if f.silenced or f.killed:
            setattr(c, f"{way}_dropped_silenced", getattr(c, f"{way}_dropped_silenced") + 1)
            return None
        if f.loss > 0.0 or f.delays:
            d = self.injector.fate(f)
            if d is None:
                setattr(c, f"{way}_dropped_loss", getattr(c, f"{way}_dropped_loss") + 1)
            return d
        return 0.0

    def _send(self, i: int, buf: bytes) -> None:
        d = self._fate(i, "tx")
        if d is None:
            return
        if d > 0.0:
            self.delayed.push(self.t + d, ("tx", i, buf))
            return
        self._transmit(i, buf)

    def _transmit(self, i: int, buf: bytes) -> None:
        if self.signers is not None:
            buf = self.signers[i].sign(buf)
        c = self.counters[i]
        c.tx_messages += 1
        u = self.udp[i]
        if u is not None and not u.send(buf):
            c.tx_errors += 1
        s = self.tcp[i]
        if s is not None and s.clients:
            s.send(buf)

    def _poll_io(self, timeout: float) -> None:
        try:
            events = self._sel.select(timeout)
        except (OSError, ValueError):  # selector closed during shutdown
            return
        if not events:
            return
        with self._lock:
            for key, _mask in events:
                kind, i = key.data[0], key.data[1]
                if kind == "udp":
                    self._on_udp(i)
                elif kind == "tcpl":
                    self._on_tcp_accept(i)
                elif kind == "tcpc":
                    self._on_tcp_data(i, key.data[2])

    def _on_udp(self, i: int) -> None:
        u = self.udp[i]
        if u is None:
            return
        for data, addr in u.recv():
            d = self._fate(i, "rx")
            if d is None:
                continue
            if d > 0.0:
                self.delayed.push(self.t + d, ("rx", i, data, addr))
                continue
            self._deliver(i, data, addr)

    def _deliver(self, i: int, data: bytes, addr: tuple[str, int]) -> None:
        u = self.udp[i]
        if u is None:
            return
        u.learn(addr)  # PX4 replies to the last sender
        ep = self.endpoints[i]
        ep.on_datagram(data, self.t)
        ep.flush_events(self.t)

    def _on_tcp_accept(self, i: int) -> None:
        srv = self.tcp[i]
        if srv is None:
            return
        for c in srv.accept():
            self._sel.register(c.sock, selectors.EVENT_READ, ("tcpc", i, c.sock.fileno()))
            self._transmit(i, self.encoder.heartbeat(i))

    def _on_tcp_data(self, i: int, fd: int) -> None:
        srv = self.tcp[i]
        if srv is None:
            return
        client = srv.clients.get(fd)
        if client is None:
            return
        data = srv.recv(fd)
        if data is None:
            with _teardown():
                self._sel.unregister(client.sock)
            return
        if not data:
            return
        f = self.faults[i]
        c = self.counters[i]
        ep = self.endpoints[i]
        c.rx_bytes += len(data)
        if f.silenced or f.killed:
            c.rx_dropped_silenced += 1
            return
        for msg in ep.parse(client.parser, data):
            d = self._fate(i, "rx")
            if d is None:
                continue
            if d > 0.0:
                self.delayed.push(self.t + d, ("rxmsg", i, msg))
                continue
            ep.dispatch(msg, self.t)
        ep.flush_events(self.t)

    def _pump_delayed(self, t: float) -> None:
        for item in self.delayed.pop_due(t):
            kind, i = item[0], item[1]
            f = self.faults[i]
            if f.killed or f.silenced:
                continue
            if kind == "tx":
                self._transmit(i, item[2])
            elif kind == "rx":
                self._deliver(i, item[2], item[3])
            else:
                self.endpoints[i].dispatch(item[2], t)
                self.endpoints[i].flush_events(t)

    # --- kill / reboot ------------------------------------------------------------------------

    def _close_sockets(self, i: int) -> None:
        u = self.udp[i]
        if u is not None:
            with _teardown():
                self._sel.unregister(u.sock)
            u.close()
            self.udp[i] = None
        s = self.tcp[i]
        if s is not None:
            for c in list(s.clients.values()):
                with _teardown():
                    self._sel.unregister(c.sock)
            with _teardown():
                self._sel.unregister(s.sock)
            s.close()
            self.tcp[i] = None

    def _reopen_sockets(self, i: int) -> None:
        lp, sp, tp = self._listen_ports[i], self._send_ports[i], self._tcp_ports[i]
        if lp is not None and sp is not None:
            u = UdpEndpoint(self.bind, lp, self.target_host, sp)
            self.udp[i] = u
            self._sel.register(u.sock, selectors.EVENT_READ, ("udp", i))
        if tp is not None:
            srv = TcpServer(self.bind, tp)
            self.tcp[i] = srv
            self._sel.register(srv.sock, selectors.EVENT_READ, ("tcpl", i))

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

