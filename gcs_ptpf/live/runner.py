"""The live loop: telemetry in, the control core, acceleration setpoints out, safely.

One thread, one ``selectors`` loop over every vehicle's link. Phases:

1. **connect**: wait for every vehicle's heartbeat (error naming the missing vehicles);
2. **localise**: ask for LOCAL_POSITION_NED at the loop rate (MAV_CMD_SET_MESSAGE_INTERVAL) and
   for GPS_GLOBAL_ORIGIN / HOME_POSITION (MAV_CMD_REQUEST_MESSAGE), place each vehicle's local
   frame in the mission frame (:class:`~gcs_ptpf.frames.VehicleFrames`), and check
   ``|e(0)| < rho0`` per vehicle and axis (refuse, or widen rho0 if told to);
3. **handshake** per vehicle (:mod:`gcs_ptpf.live.session`): PX4 stream, arm, OFFBOARD;
   ArduPilot GUIDED, arm, take-off;
4. **mission**: at every tick of mission time the filters advance once, and each vehicle is
   answered (one setpoint) as soon as its sample of the tick arrives, from its own state, by the
   control core (:class:`~gcs_ptpf.core.law.FormationLaw`, the simulator's law); supervision
   (telemetry timeout, geofence, non-finite commands) puts a vehicle on hold;
5. **stop**: at the mission's end, on Ctrl-C or SIGTERM, or when every vehicle is out: every
   vehicle to Hold (PX4) or BRAKE (ArduPilot; then LOITER with ``flight.hold = "loiter"``), and
   optionally land.

Every message received and sent goes to the two-way .tlog; a sidecar ``<log>.json`` records what
the replay needs to reproduce every setpoint (the resolved frames, the tick rate, widened
envelopes).

This module runs the phases; the parts live apart: the tick grid and its phase lock
(:mod:`~gcs_ptpf.live.tick_grid`), one tick's answers and the setpoints sent
(:mod:`~gcs_ptpf.live.dispatch`), who stays in the loop (:mod:`~gcs_ptpf.live.supervision`), the
metrics' late fold (:mod:`~gcs_ptpf.live.judge`), ADS-B traffic as obstacles
(:mod:`~gcs_ptpf.live.adsb`), and what the flight leaves (:mod:`~gcs_ptpf.live.outputs`: the
result, the sidecar, the exit status). Their public names stay importable from here.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import selectors
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.autopilots import HandshakeFailedError, by_name, for_heartbeat, lookup_name
from gcs_ptpf.autopilots import autopilot_name as autopilot_name
from gcs_ptpf.autopilots import registered as registered_autopilots
from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.law import FormationLaw, LawOutput, Obstacles
from gcs_ptpf.core.repair import graph_record, repair_graph
from gcs_ptpf.core.topology import TopologyError
from gcs_ptpf.errors import StartupError
from gcs_ptpf.frames import VehicleFrames
from gcs_ptpf.live.adsb import (
    ADSB_ALTITUDE_PRESSURE_QNH,
    ADSB_BARO_MARGIN,
    ADSB_VALID_ALTITUDE,
    ADSB_VALID_COORDS,
    ADSB_VALID_HEADING,
    ADSB_VALID_VELOCITY,
    ADSB_VERTICAL_VELOCITY_VALID,
    adsb_obstacle,
    with_adsb,
)
from gcs_ptpf.live.clock import VehicleClock, WallClock
from gcs_ptpf.live.dispatch import F32_MAX, TickAnswers, send_setpoints
from gcs_ptpf.live.judge import Judge
from gcs_ptpf.live.latest import LatestStates
from gcs_ptpf.live.outputs import (
    EXIT_ALL_OUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_STARTUP,
    EXIT_TERMINATED,
    EXIT_VEHICLES_LOST,
    RunResult,
    _percentiles,
    accumulator,
    atomic_write_text,
    exit_code,
    percentiles,
    record_tick,
    run_result,
    write_sidecar,
)
from gcs_ptpf.live.params import ParamSession, apply_params, restore_params
from gcs_ptpf.live.session import VehicleSession
from gcs_ptpf.live.setpoint import SetpointShaper
from gcs_ptpf.live.supervision import VehicleHealth, leave_loop, stall_problem, vehicle_faults
from gcs_ptpf.live.tick_grid import GATHER, PHASE_STEP, PHASE_TARGET, TickGrid
from gcs_ptpf.mavlink.autopilot import MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION, MSG_LOCAL_POSITION_NED
from gcs_ptpf.mavlink.link import LocalState, VehicleLink
from gcs_ptpf.metrics import MetricsAccumulator
from gcs_ptpf.mission import Mission, initial_error_summary
from gcs_ptpf.trajectory import TrajectoryRecorder

log = logging.getLogger("gcs_ptpf.live")
#: start-up and stop progress lines (connecting, EKF origins, handshake, stop); INFO, so silent
#: unless enabled: `gcs-ptpf run` / `demo` turn it on (live/command.py)
progress = logging.getLogger("gcs_ptpf.live.progress")

#: s (wall) between reads of every link whatever the selector says (see LiveRunner.pump)
SWEEP = 0.05
#: wall s to get the PARAM_VALUE answers
PARAM_TIMEOUT = 5.0
#: wall s between two "vehicle N: waiting for ..." lines while the vehicles get ready
PROGRESS_EVERY = 5.0
#: up to this many vehicles, progress says "connected" / "stopped" per vehicle (else a count)
PROGRESS_PER_VEHICLE = 12

TruthSource = Callable[[], tuple[float, NDArray[np.float64], NDArray[np.float64]]]


@dataclass
class RunOptions:
    """How to run a mission live. Defaults fly real vehicles at 1x on the wall clock."""

    speedup: float = 1.0  # the vehicles' clock runs this much faster than the wall clock
    clock: str = "wall"  # "wall" or "vehicle" (mission time from telemetry time_boot_ms)
    widen_rho0: bool = False
    land: bool | None = None  # None: the mission's flight.end_action
    duration: float | None = None
    tlog_path: Path | None = None
    truth: TruthSource | None = None  # ground truth to judge by (mock vehicles)
    status: str = "auto"  # "auto", "rich", "line", "none"
    startup_timeout: float = 60.0  # wall seconds for the whole start-up
    stop_timeout: float = 10.0  # wall seconds to get every vehicle into its stop mode
    install_signal_handlers: bool = True
    stop_event: threading.Event | None = None


class LiveRunner:
    """Fly ``mission`` over ``links`` (one per vehicle, in mission order)."""

    def __init__(self, mission: Mission, links: list[VehicleLink], options: RunOptions | None = None,
                 writer: Any = None) -> None:
        if not math.isfinite(mission.law.controller.a_max):
            raise StartupError("controller.a_max is inf: a live flight needs a finite acceleration "
                               "limit (a multirotor gives ~10 m/s^2); set [controller] a_max in "
                               f"{mission.source}")
        if len(links) != mission.vehicles.count:
            raise StartupError(f"{len(links)} links for {mission.vehicles.count} vehicles")
        self.mission = mission
        self.links = links
        self.opt = options or RunOptions()
        self.writer = writer
        self.rate = mission.flight.rate
        self.h = 1.0 / self.rate
        self.events: list[dict[str, Any]] = []
        self.stop_reason: str | None = None
        self._stop = self.opt.stop_event or threading.Event()
        self._sel = selectors.DefaultSelector()
        self._watched: list[tuple[Any, int]] = [(None, -1)] * len(links)  # (generation, fd)
        for i, link in enumerate(links):
            self._watch(i, link)
        self._last_sweep = -math.inf
        self.clock: WallClock | VehicleClock = (
            VehicleClock(self.opt.speedup) if self.opt.clock == "vehicle" else WallClock(self.opt.speedup))
        self.latest = LatestStates(len(links))
        self.shaper = SetpointShaper(mission, len(links), self.h)
        self.param_session: ParamSession | None = None
        self.spray = None
        if mission.spray is not None:
            from gcs_ptpf.field.spray import SprayDriver

            self.spray = SprayDriver(mission.spray, len(links))
        for i, link in enumerate(links):
            if link.local is not None:  # read before the runner existed
                self.latest.update(i, link.local)
            link.on_local = lambda link, s, i=i: self._on_sample(i, link, s)
            # udpin: the address pinned at connect stays the vehicle's until it has been silent
            # this long (wall s; the timeout is in mission s) and another sends its heartbeat
            link.pin_timeout = mission.flight.telemetry_timeout / max(self.opt.speedup, 1e-9)
            link.on_event = lambda kind, info, i=i: self.event(kind, i + 1, **info)
        self.sessions = [
            VehicleSession(link, mission.flight.takeoff_height, mission.flight.stream_before_offboard,
                           autopilot_takeoff=mission.flight.takeoff == "autopilot",
                           hold=mission.flight.hold)
            for link in links
        ]
        self.health = [VehicleHealth() for _ in links]
        self._active = np.ones(len(links), dtype=bool)  # mirrors health[i].active, for masks
        self.frames: VehicleFrames | None = None
        self.law: FormationLaw | None = None
        #: the graph in force from each time on (metrics.json "graph"; docs/graph-repair.md)
        self.graph_history: list[dict[str, Any]] = [graph_record(0.0, mission.law.graph)]
        self._last_hb = -math.inf
        self._gc_frozen = False
        self.tick_grid = TickGrid(self.h)  # when each tick closes, locked to the telemetry
        self.tick_times: list[float] = []
        self.group_counts: list[int] = []  # per tick: groups of vehicles answered together
        self.latencies: list[float] = []
        self.core_times: list[float] = []
        self.status_cb: Callable[[LiveRunner, LawOutput | None, float], None] | None = None

    def _on_sample(self, i: int, link: VehicleLink, s: LocalState) -> None:
        """Vehicle ``i``'s LOCAL_POSITION_NED, as it is decoded: the state table and the clock."""
        self.latest.update(i, s)
        if not isinstance(self.clock, VehicleClock):
            return
        if i == 0:
            self.clock.observe(s.time_boot_ms, s.received)
            return
        # The reference vehicle (the first) is silent: keep the clock alive from the others.
        ref = self.links[0].local
        if ref is None or (s.received - ref.received) * self.opt.speedup > 0.2:
            self.clock.observe(s.time_boot_ms, s.received)

    # --- plumbing ------------------------------------------------------------------------

    def event(self, kind: str, vehicle: int | None = None, **info: Any) -> None:
        e = {"t_wall": time.time(), "kind": kind, **({"vehicle": vehicle} if vehicle else {}), **info}
        self.events.append(e)
        log.info("%s %s", kind, {k: v for k, v in e.items() if k not in ("t_wall", "kind")})

    def _watch(self, i: int, link: VehicleLink) -> None:
        """(Re-)register link ``i``'s descriptor. A TCP link that reconnects (or a tcpin link
        that accepts) gets a new socket that often reuses the old number: compare the
        transport's generation too (VehicleLink.descriptor)."""
        try:
            port, fd = link.descriptor()
        except (OSError, ValueError):
            port, fd = None, -1
        old_port, old_fd = self._watched[i]
        if port == old_port and fd == old_fd:
            return
        if old_fd >= 0:
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._sel.unregister(old_fd)
        self._watched[i] = (port, -1)
        if fd >= 0:
            try:
                self._sel.register(fd, selectors.EVENT_READ, link)
                self._watched[i] = (port, fd)
            except (KeyError, ValueError, OSError):
                pass

    def pump(self, timeout: float) -> None:
        """Wait up to ``timeout`` wall seconds for input, then read everything available.

        Only the links whose descriptor is readable are read; every SWEEP s all links are (a
        link without a selectable descriptor, or one that reconnected, is still served). Reading
        all N links on every call costs N empty recvfrom calls each time, which at N = 50 was
        most of the loop's time."""
        for key, _ in self._sel.select(max(timeout, 0.0)):
            key.data.poll()
        now = time.monotonic()
        if now - self._last_sweep >= SWEEP:
            self._last_sweep = now
            for i, link in enumerate(self.links):
                link.poll()
                self._watch(i, link)
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            for link in self.links:
                link.send_heartbeat()

    def stopped(self) -> bool:
        if self._stop.is_set():
            if self.stop_reason is None:  # set from outside (RunOptions.stop_event)
                self.stop_reason = "stop requested"
            return True
        return False

    def request_stop(self, reason: str = "stop requested") -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self._stop.set()

    # --- phases --------------------------------------------------------------------------

    def connect(self) -> None:
        timeout = self.mission.flight.heartbeat_timeout
        progress.info("connecting to %d vehicle(s): waiting for a heartbeat from each "
                      "(flight.heartbeat_timeout %g s) ...", len(self.links), timeout)
        t_start = time.monotonic()
        deadline = t_start + timeout
        last_progress = t_start
        while time.monotonic() < deadline and not self.stopped():
            self.pump(0.05)
            if all(link.heartbeat is not None for link in self.links):
                break
            now = time.monotonic()
            if now - last_progress >= PROGRESS_EVERY:
                last_progress = now
                for link in self.links:
                    if link.heartbeat is None:
                        progress.info("vehicle %d: waiting for a heartbeat (system %d on %s), %.0f s",
                                      link.index + 1, link.sysid, link.endpoint, now - t_start)
        missing = [link for link in self.links if link.heartbeat is None]
        if missing:
            names = ", ".join(f"vehicle {link.index + 1} (system {link.sysid} on {link.endpoint})"
                              for link in missing)
            raise StartupError(f"no heartbeat after {self.mission.flight.heartbeat_timeout:g} s from {names}")
        for link in self.links:
            ap = link.autopilot
            if lookup_name(ap) is None:
                # never a PX4 handshake by default: the vehicle says it is something else (a
                # typed UnknownAutopilotError, one line naming the vehicle and what is flown)
                who = f"vehicle {link.index + 1} (system {link.sysid} on {link.endpoint})"
                if link.heartbeat is not None:
                    for_heartbeat(link.heartbeat.autopilot, who)
                by_name(str(ap), who)
            mode = link.heartbeat.mode if link.heartbeat else ""
            if len(self.links) <= PROGRESS_PER_VEHICLE:
                progress.info("vehicle %d: connected, %s, mode %s", link.index + 1, ap, mode or "?")
            self.event("connected", link.index + 1, autopilot=ap, mode=mode,
                       **({"address": link.pinned_address} if link.pinned_address else {}))
        if len(self.links) > PROGRESS_PER_VEHICLE:
            aps = [link.autopilot for link in self.links]
            progress.info("connected to all %d vehicles (%s)", len(self.links),
                          ", ".join(f"{aps.count(a)} {a}" for a in sorted(set(aps), key=str)))

    def check_stall(self) -> None:
        """Refuse a vehicle that would fly on its last command longer than flight.max_stall if
        the ground station stalled or died: its offboard-loss timeout (PX4 COM_OF_LOSS_T,
        ArduPilot GUID_TIMEOUT), read with PARAM_REQUEST_READ before anything is armed. PX4's
        COM_OBL_RC_ACT (what it does then) is read and recorded with it."""
        max_stall = self.mission.flight.max_stall
        if not math.isfinite(max_stall):
            return
        # the offboard-loss timeout first (checked against flight.max_stall), then what is recorded
        wanted = [ap.stall_params if (ap := lookup_name(link.autopilot)) else () for link in self.links]
        progress.info("reading each vehicle's offboard-loss timeout (%s) ...",
                      ", ".join(sorted({n[0] for n in wanted if n})) or "none")
        deadline = time.monotonic() + PARAM_TIMEOUT
        last_req = -math.inf
        while not self.stopped():
            now = time.monotonic()
            if now - last_req >= 0.5:
                last_req = now
                for link, names in zip(self.links, wanted, strict=True):
                    for name in names:
                        if link.param(name) is None:
                            link.request_param(name)
            self.pump(0.05)
            if all(link.param(n) is not None for link, names in zip(self.links, wanted, strict=True)
                   for n in names) or now > deadline:
                break
        problems = []
        for link, names in zip(self.links, wanted, strict=True):
            if not names:
                continue
            who = f"vehicle {link.index + 1} (system {link.sysid})"
            name = names[0]
            value = link.param(name)
            self.event("stall_params", link.index + 1, **{n: link.param(n) for n in names})
            problem = stall_problem(who, name, value, max_stall, PARAM_TIMEOUT, link.saw_signed)
            if problem is not None:
                problems.append(problem)
        if problems:
            raise StartupError("; ".join(problems))

    def localise(self) -> None:
        specs = self.mission.vehicles.specs
        need_origin = [s.local_offset is None and s.local_origin is None for s in specs]
        # a fresh ArduCopter SITL needs ~40 s for its EKF to set an origin: wait up to
        # flight.ready_timeout, saying every PROGRESS_EVERY s who is still awaited and for what
        ready_timeout = self.mission.flight.ready_timeout
        progress.info("waiting for each vehicle's LOCAL_POSITION_NED%s (flight.ready_timeout %g s) ...",
                      " and EKF origin" if any(need_origin) else "", ready_timeout)
        t_start = time.monotonic()
        deadline = t_start + ready_timeout
        last_req = -math.inf
        last_progress = t_start
        while not self.stopped():
            now = time.monotonic()
            if now - last_progress >= PROGRESS_EVERY:
                last_progress = now
                for link, need in zip(self.links, need_origin, strict=True):
                    what = ("LOCAL_POSITION_NED" if link.local is None
                            else "EKF origin (GPS_GLOBAL_ORIGIN)" if need and link.origin is None else None)
                    if what is not None:
                        log.warning("vehicle %d: waiting for %s, %.0f s (flight.ready_timeout %g s)",
                                    link.index + 1, what, now - t_start, ready_timeout)
            if now - last_req > 1.0:
                last_req = now
                for link, need in zip(self.links, need_origin, strict=True):
                    if link.local is None or link.rate_hz < 0.5 * self.rate:
                        link.request_interval(MSG_LOCAL_POSITION_NED, self.rate)
                    if need and link.origin is None:
                        link.request_message(MSG_GPS_GLOBAL_ORIGIN)
                        link.request_message(MSG_HOME_POSITION)
            self.pump(0.05)
            have = [link.local is not None and (link.origin is not None or not need)
                    for link, need in zip(self.links, need_origin, strict=True)]
            if all(have) and self.clock.ready:
                break
            if now > deadline:
                lacking = [f"not ready after {ready_timeout:g} s (flight.ready_timeout)"]
                for link, need in zip(self.links, need_origin, strict=True):
                    if link.local is None:
                        lacking.append(f"vehicle {link.index + 1}: no LOCAL_POSITION_NED")
                    elif need and link.origin is None:
                        lacking.append(f"vehicle {link.index + 1}: no GPS_GLOBAL_ORIGIN (give "
                                       "vehicle.local_origin or local_offset if it has no GPS)")
                raise StartupError("; ".join(lacking))
        self.frames = self._build_frames()

    def _build_frames(self) -> VehicleFrames:
        mo = self.mission.origin
        rots, offs = [], []
        for link, spec in zip(self.links, self.mission.vehicles.specs, strict=True):
            if spec.local_offset is not None:
                f = VehicleFrames.from_offsets([spec.local_offset])
            else:
                origin = spec.local_origin or link.origin
                assert origin is not None
                f = VehicleFrames.from_origins([origin], mo)
            rots.append(f.rotations[0])
            offs.append(f.offsets[0])
        frames = VehicleFrames(np.array(rots), np.array(offs))
        for i, o in enumerate(offs):
            self.event("frame", i + 1, origin_enu=[round(float(x), 3) for x in o])
        return frames

    def states(self, rows: NDArray[np.int64] | None = None, until: float = math.inf
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Latest mission-frame positions, velocities (k, 3) and telemetry ages (k,) [mission s]
        of the vehicles ``rows`` (all by default).

        On the vehicles' shared clock the ages are judged at mission clock ``until`` at the
        latest (a tick's close): a vehicle answered late, after a stall of the loop, is judged
        on its tick's grid like the others, so a loss is dated the same live and in replay."""
        idx = np.arange(len(self.links)) if rows is None else rows
        # Mock swarms share one simulated clock: judge age on it (a slow mock is not a lost
        # one). Real vehicles boot at different times: judge by receive time.
        shared = min(self.clock.now(), until) if isinstance(self.clock, VehicleClock) else None
        tbl = self.latest
        age = tbl.ages(idx, shared, time.monotonic(), self.opt.speedup)
        assert self.frames is not None
        P, Q = self.frames.rows_to_mission(idx, tbl.position[idx], tbl.velocity[idx])
        return P, Q, age

    def check_initial(self) -> None:
        """|e1(0)| < rho0 per vehicle and axis, with the filters' initial state (Theorem 2)."""
        P, _Q, _age = self.states()
        m = self.mission
        e = m.initial_errors(P)
        rho0 = m.law.position_envelope.rho0
        bad = np.argwhere(np.abs(e) >= rho0)
        if not bad.size:
            return
        if not (self.opt.widen_rho0 or m.flight.widen_rho0):
            items = initial_error_summary(e, rho0, [v.number for v in m.vehicles.specs], digits=2)
            raise StartupError("initial formation errors exceed the envelope (the guarantee needs "
                               f"|e(0)| < rho0): {items}; move the vehicles or run with --widen-rho0")
        widened = np.maximum(rho0, np.abs(e).max(axis=0) * 1.1 + 0.1)
        pe = m.law.position_envelope
        env = Envelope.create(widened, pe.rho_inf, pe.l, pe.settling_time)
        self.mission = replace(m, law=replace(m.law, position_envelope=env))
        self.event("widened_rho0", rho0=widened.tolist())

    def warm_up(self) -> None:
        """Run the control core and the metrics once before take-off: the first call of a
        compiled kernel loads (or compiles) it, which must not stall the first ticks."""
        P, Q, _age = self.states()
        law = FormationLaw(self.mission.law)
        law.start(0.0)
        obs = self.mission.obstacles
        for t in (0.0, self.h):
            out = law.step(t, P, Q, obs.at(t) if obs.count else None)
        law.advance(2 * self.h)
        law.command_rows(2 * self.h, np.arange(1), P[:1], Q[:1], obs.at(0.0) if obs.count else None)
        acc = self._accumulator()
        acc.update(0.0, P, Q, out.q1, out.terms.v, out.rho1, out.rho2, self.mission.reference.position(0.0),
                   out.u, obs.at(0.0).position if obs.count else None, out.avoid_active,
                   out.saturated, out.nonfinite, out.raw_norm)
        self.frames.vector_to_local(out.u)  # type: ignore[union-attr]
        # Everything alive now lives for the whole flight: take it out of the cyclic garbage
        # collector's reach, or a full collection (20-50 ms over numba's and pymavlink's
        # objects) stalls the loop for one to several ticks now and then. Undone after the run.
        gc.collect()
        gc.freeze()
        self._gc_frozen = True

    def handshake(self) -> None:
        now = time.monotonic()
        for s in self.sessions:
            s.begin_start(now)
        progress.info("handshake (%s), at most %g s ...",
                      "; ".join(f"{a.label}: {a.start_summary}" for a in registered_autopilots()),
                      self.opt.startup_timeout)
        deadline = now + self.opt.startup_timeout
        next_tick = time.monotonic()
        last_progress = now
        while not self.stopped():
            if time.monotonic() - last_progress >= PROGRESS_EVERY:
                last_progress = time.monotonic()
                for s in self.sessions:
                    if not s.ready:
                        progress.info("vehicle %d: handshake step %s", s.link.index + 1, s.phase)
            self.pump(max(0.0, next_tick - time.monotonic()))
            if time.monotonic() < next_tick:
                continue
            next_tick += self.h / self.opt.speedup
            mission_now = self.clock.now()
            for s in self.sessions:
                if s.streams:
                    s.link.send_accel_setpoint(0, (0.0, 0.0, 0.0))
                s.advance(time.monotonic(), mission_now)
            failed = [s.error for s in self.sessions if s.error is not None]
            if failed:
                raise HandshakeFailedError(failed)  # typed (result, origin) per vehicle, one line
            if all(s.ready for s in self.sessions):
                break
            if time.monotonic() > deadline:
                slow = ", ".join(f"vehicle {s.link.index + 1} in {s.phase}" for s in self.sessions
                                 if not s.ready)
                raise StartupError(f"start-up did not finish in {self.opt.startup_timeout:g} s: {slow}")
        for s in self.sessions:
            self.event("ready", s.link.index + 1, mode=s.link.heartbeat.mode if s.link.heartbeat else "")
        if all(s.ready for s in self.sessions):
            progress.info("all %d vehicle(s) ready: flying the mission", len(self.sessions))

    # --- mission -------------------------------------------------------------------------

    def fly(self) -> tuple[MetricsAccumulator, MetricsAccumulator | None, TrajectoryRecorder,
                           TrajectoryRecorder | None, int, int]:
        m = self.mission
        law = self.make_law()
        self.law = law
        n = len(self.links)
        obstacles = m.obstacles
        acc = self._accumulator()
        acc_truth = self._accumulator() if self.opt.truth is not None else None
        rec = TrajectoryRecorder(n, obstacles.count, 1024)
        rec_truth = TrajectoryRecorder(n, obstacles.count, 1024) if acc_truth is not None else None
        duration = self.opt.duration or m.duration
        t0 = self.mission_start()
        self._mark_start(t0)
        k = 0
        ticks = missed = 0
        last_status = -math.inf
        fence_lo, fence_hi = m.flight.geofence_min, m.flight.geofence_max
        seen = np.zeros(n, dtype=np.int64)
        timeout = m.flight.telemetry_timeout
        judge = Judge(acc, acc_truth, self.health, timeout + 2 * self.h)
        while not self.stopped():
            t_k = k * self.h
            if t_k > duration + 1e-9:
                self.request_stop("mission complete")
                break
            # Tick t_k answers the samples that arrive in (close - h, close], close = t_k plus the
            # grid's phase (locked to the telemetry, see TickGrid.lock): each vehicle at
            # once, as its sample comes in; at ``close`` the silent ones on their last state.
            close = self.tick_grid.close(t0, t_k)
            late = self.tick_grid.ticks_behind(self.clock.now(), close)
            if late >= 1:  # fell behind (a stall): skip to the current tick rather than fly late
                missed += late
                k += late
                t_k = k * self.h
                close = self.tick_grid.close(t0, t_k)
                if t_k > duration + 1e-9:
                    self.request_stop("mission complete")
                    break
            out, P, Q, seen, arrivals = self._dispatch(law, t_k, close, seen, obstacles, timeout,
                                                       fence_lo, fence_hi)
            if self.spray is not None:  # a field job: each sprayer on over the field only
                self.spray.update(self.links, P, self._active)
            if self.stopped() and not arrivals:
                break
            self._lock_phase(self._phase_error(close, arrivals))
            judged = self._judge_tick(judge, rec, rec_truth, t_k, P, Q, out)
            ticks += 1
            if not judged.any():
                # Nothing left to fly: the flight ends now (a mission "completed" on stale
                # states would be a flight that never happened).
                self.request_stop("all vehicles out")
                break
            if self.status_cb is not None and time.monotonic() - last_status > 0.25:
                last_status = time.monotonic()
                self.status_cb(self, out, t_k)
            k += 1
        judge.flush()
        return acc, acc_truth, rec, rec_truth, ticks, missed

    def _judge_tick(self, judge: Judge, rec: TrajectoryRecorder, rec_truth: TrajectoryRecorder | None,
                    t_k: float, P: NDArray, Q: NDArray, out: LawOutput) -> NDArray[np.bool_]:
        """Record tick ``t_k`` (states ``P``, ``Q``; the law's output) and hand it to the judge,
        from telemetry and, against mock vehicles, from ground truth; returns the vehicles
        judged: those still in the loop after this tick's supervision. One that left it (lost,
        fenced, on hold) is never scored on its frozen or abandoned state, nor over the blind
        window between its last sample and its loss (see :class:`Judge`)."""
        obstacles = self.mission.obstacles
        obs = obstacles.at(t_k) if obstacles.count else None
        P_d = self.mission.reference.position(t_k)
        o_pos = obs.position if obs is not None else None
        judged = self._active.copy()
        args_t = None
        self._record(rec, t_k, P, Q, out, P_d, obs)
        if judge.acc_truth is not None and rec_truth is not None and self.opt.truth is not None:
            _tt, Pt, Qt = self.opt.truth()
            args_t = (t_k, Pt, Qt, out.q1, out.terms.v, out.rho1, out.rho2, P_d, out.u,
                      o_pos, out.avoid_active, out.saturated, out.nonfinite, out.raw_norm)
            self._record(rec_truth, t_k, Pt, Qt, out, P_d, obs)
        judge.add(t_k, judged, (t_k, P, Q, out.q1, out.terms.v, out.rho1, out.rho2, P_d, out.u,
                                o_pos, out.avoid_active, out.saturated, out.nonfinite,
                                out.raw_norm), args_t)
        return judged

    # --- the two hooks a distributed agent (gcs_ptpf.agent.runner) replaces -------------

    def make_law(self) -> FormationLaw:
        """The law stepper the mission flies: ``advance(t)``, ``command_rows(...)`` and
        ``state`` as :class:`FormationLaw` has them (the central law, started at 0)."""
        law = FormationLaw(self.mission.law)
        law.start(0.0)
        return law

    def mission_start(self) -> float:
        """The clock value at which mission time 0 is: now (a distributed agent waits for the
        swarm's agreed start instead)."""
        return self.clock.now()

    def _fresh(self, seen: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Per vehicle: active and a sample newer than the previous tick's."""
        return self._active & self.latest.fresh(seen)

    def _dispatch(self, law: FormationLaw, t_k: float, close: float, seen: NDArray[np.int64],
                  obstacles: Any, timeout: float, lo: NDArray, hi: NDArray
                  ) -> tuple[LawOutput, NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
                             list[float]]:
        """Answer every vehicle for tick ``t_k``, each as soon as its fresh sample is in.

        The filters need no vehicle state: they advance once, at the tick's first answer. Each
        vehicle's command depends on its own state only (:meth:`FormationLaw.command_rows`), so
        a vehicle is answered the moment its sample arrives (those that arrive together,
        together): the telemetry-to-setpoint latency is the loop's own work, whatever the
        vehicles' sampling phases. At ``close`` (mission clock) the vehicles still unanswered
        are answered on their last states. Returns the tick's whole output and the states used
        (N, 3), for the metrics and the record, the sequence number of each vehicle's sample
        used (a sample that arrives after its vehicle was answered is for the next tick), and
        the arrival times of the fresh samples (for the phase lock).
        """
        n = len(self.links)
        self.pump(0.0)  # what arrived while the last tick closed
        c0 = time.perf_counter()
        law.advance(t_k)
        core = time.perf_counter() - c0
        busy = core
        arrivals: list[float] = []
        obs = obstacles.at(t_k) if obstacles.count else None
        obs = self._with_adsb(obs, t_k)
        ans = TickAnswers(n, 0 if obs is None else obs.count,
                          law.state.data[0].copy(), law.state.data[1].copy())  # type: ignore[union-attr]
        served = np.zeros(n, dtype=bool)
        used = seen.copy()
        tbl = self.latest
        deadline = close
        groups = 0
        while True:
            due = self.clock.now() >= deadline or self.stopped()
            active = self._active.copy()
            todo = (active & ~served) if due else (self._fresh(seen) & ~served)
            if todo.any() and not due and (active & ~served & ~todo).any():
                # Others are still to come: give them GATHER s after the first of these
                # samples, so that samples arriving together are answered as one group (each
                # group has a fixed cost; see docs/live-loop.md).
                hold = float(tbl.received[todo].min()) + GATHER - time.monotonic()
                if hold > 0:
                    self.pump(min(hold, self.clock.wall_at(deadline) - time.monotonic()))
                    continue
            if todo.any():
                w0 = time.perf_counter()
                rows = np.flatnonzero(todo)
                seq, received = tbl.seq[rows], tbl.received[rows]
                arrivals.extend(received[seq > seen[rows]].tolist())
                used[rows] = seq
                core += self._answer(law, t_k, close, rows, obs, ans, timeout, lo, hi)
                ok = (seq > 0) & self._active[rows]  # this sample's arrival -> its setpoint
                self.latencies.extend((time.monotonic() - received[ok]).tolist())
                served[rows] = True
                busy += time.perf_counter() - w0
                groups += 1
            if due or not (active & ~served).any():
                break
            wait = self.clock.wall_at(deadline) - time.monotonic()
            self.pump(min(max(wait, 0.0), 0.005))
        # Vehicles out of the loop: their commands for the record only (not sent); their stop
        # requests, with retries.
        rest = np.flatnonzero(~served)
        if rest.size:
            Pr, Qr, _age = self.states(rest)
            o = law.command_rows(t_k, rest, Pr, Qr, obs)
            ans.fill(rest, Pr, Qr, o, o.u)
        now = time.monotonic()
        for i, hl in enumerate(self.health):
            if not hl.active:
                self.sessions[i].advance(now, 0.0)
        self.core_times.append(core)
        self.tick_times.append(busy)
        self.group_counts.append(groups)
        return ans.output(t_k), ans.P, ans.Q, used, arrivals

    def _answer(self, law: FormationLaw, t_k: float, close: float, rows: NDArray[np.int64],
                obs: Obstacles | None, ans: TickAnswers, timeout: float, lo: NDArray, hi: NDArray
                ) -> float:
        """Answer the vehicles ``rows`` of tick ``t_k`` together: their states, the law, the
        supervision, one setpoint each; returns the seconds spent in the control core."""
        Pr, Qr, age = self.states(rows, until=close)
        c1 = time.perf_counter()
        PL, QL = self.shaper.law_state(rows, Pr, Qr)
        o = law.command_rows(t_k, rows, PL, QL, obs)
        setp = self.shaper.commit(rows, o.u)
        core = time.perf_counter() - c1
        ans.fill(rows, Pr, Qr, o, setp[2])
        self._supervise(t_k, rows, Pr, age, o.nonfinite, timeout, lo, hi)
        self._send(t_k, rows, setp)
        return core

    def _phase_error(self, close: float, arrivals: list[float]) -> float | None:
        """This tick's phase error (:meth:`TickGrid.error`), mission s; None without samples."""
        now_w = time.monotonic()
        return self.tick_grid.error(close, arrivals, self.clock.now(), now_w, self.opt.speedup)

    def _lock_phase(self, err: float | None) -> None:
        """Move the tick grid towards the telemetry's phase (:meth:`TickGrid.lock`)."""
        self.tick_grid.lock(err)

    @property
    def _phase(self) -> float:
        """The tick grid's shift, mission s (read by tests and by the agent runner)."""
        return self.tick_grid.phase

    @_phase.setter
    def _phase(self, value: float) -> None:
        self.tick_grid.phase = value

    def _accumulator(self) -> MetricsAccumulator:
        return accumulator(self.mission)

    def _record(self, rec: TrajectoryRecorder, t: float, P: NDArray, Q: NDArray, out: LawOutput,
                P_d: NDArray, obs: Obstacles | None) -> None:
        record_tick(rec, self.mission, t, P, Q, out, P_d, obs)

    def _with_adsb(self, obs: Obstacles | None, t: float) -> Obstacles | None:
        """The mission's obstacles plus the aircraft the vehicles report (:func:`with_adsb`)."""
        return with_adsb(obs, self.links, self.mission, self.opt.speedup)

    def _supervise(self, t: float, rows: NDArray[np.int64], P: NDArray, age: NDArray,
                   nonfinite: NDArray, timeout: float, lo: NDArray, hi: NDArray) -> None:
        """Telemetry age, geofence and a finite command, for the vehicles ``rows`` (states P):
        a vehicle that fails one leaves the loop (:func:`vehicle_faults`), and is stopped."""
        for r, reason in vehicle_faults(P, age, nonfinite, timeout, lo, hi):
            i = int(rows[r])
            if not self.health[i].active:
                continue
            self._deactivate(i, reason, t, P[r], float(age[r]))
            self.event("vehicle_out", i + 1, t=round(t, 3), reason=reason,
                       position=self.health[i].position)
            self.sessions[i].begin_stop(time.monotonic(), land=False)

    def _deactivate(self, i: int, reason: str, t: float, position: NDArray | None = None,
                    age: float = 0.0) -> None:
        """Vehicle ``i`` leaves the loop (its health and the loop's mask, together)."""
        leave_loop(self.health[i], reason, t, position, age)
        self._active[i] = False
        self._repair_graph(t)

    def _repair_graph(self, t: float) -> None:
        """Take every vehicle out of the loop so far out of the graph too, in this tick: the
        filters advance over the next interval on the repaired graph (Assumption 1 for the
        others, :func:`~gcs_ptpf.core.repair.repair_graph`), their states kept (no jump)."""
        lost = [i for i, hl in enumerate(self.health) if not hl.active]
        if len(lost) == len(self.health):
            return  # nothing left to fly: the loop ends this tick ("all vehicles out")
        try:
            rep = repair_graph(self.mission.law.graph, lost)
        except TopologyError as exc:  # the mission's graph was valid: cannot happen, but say so
            self.event("graph_repair_failed", t=round(t, 3), reason=str(exc))
            return
        replace_graph = getattr(self.law, "replace_graph", None)
        if replace_graph is not None:
            replace_graph(rep)
        self.event("graph_repair", t=round(t, 3), **rep.event())
        self.graph_history.append(graph_record(t, rep.graph))

    def _send(self, t: float, rows: NDArray[np.int64], setp: NDArray) -> None:
        """One setpoint to each still-active vehicle of ``rows`` (:func:`send_setpoints`)."""
        assert self.frames is not None
        send_setpoints(self.links, self.health, self.frames, self.shaper, t, rows, setp)

    def _mark_start(self, t0: float) -> None:
        self.event("mission_start", clock=round(t0, 6), rate=self.rate)
        if self.writer is not None:
            from pymavlink.dialects.v20 import ardupilotmega as mav

            gcs = mav.MAVLink(None, srcSystem=self.mission.flight.gcs_system_id, srcComponent=190)
            msg = mav.MAVLink_statustext_message(6, b"gcs-ptpf: mission start")
            self.writer.write(bytes(msg.pack(gcs)))

    def shutdown(self, land: bool) -> None:
        """Every vehicle to its stop mode (and LAND if asked), with ACKs; never raises."""
        if self.spray is not None:
            self.spray.stop(self.links)  # sprayers off first, whatever ends the flight
        now = time.monotonic()
        for s, hl in zip(self.sessions, self.health, strict=True):
            if not s.stopping or hl.active:
                s.begin_stop(now, land)
        deadline = now + self.opt.stop_timeout
        progress.info("stopping: every vehicle to %s, confirmed by ACK and heartbeat (at most %g s) ...",
                      "LAND" if land else "its hold mode", self.opt.stop_timeout)
        last_progress = now
        while time.monotonic() < deadline:
            self.pump(0.02)
            now = time.monotonic()
            for s in self.sessions:
                s.advance(now, 0.0)
            if all(s.phase in ("stopped", "failed") for s in self.sessions):
                break
            if now - last_progress >= PROGRESS_EVERY:
                last_progress = now
                for s in self.sessions:
                    if s.phase not in ("stopped", "failed"):
                        progress.info("vehicle %d: stopping, step %s", s.link.index + 1, s.phase)
        n_stopped = sum(s.phase == "stopped" for s in self.sessions)
        progress.info("stopped %d of %d vehicle(s)", n_stopped, len(self.sessions))
        for s in self.sessions:
            hb = s.link.heartbeat
            if s.phase != "stopped" or len(self.sessions) <= PROGRESS_PER_VEHICLE:
                progress.info("vehicle %d: %s, mode %s%s", s.link.index + 1,
                              "stopped" if s.phase == "stopped" else "STOP FAILED",
                              hb.mode if hb else "?", f" ({s.error})" if s.error else "")
            self.event("stopped" if s.phase == "stopped" else "stop_failed", s.link.index + 1,
                       mode=hb.mode if hb else "?", error=None if s.error is None else str(s.error),
                       **({"result": s.error.result.name} if s.error is not None else {}))

    # --- the whole run -------------------------------------------------------------------

    def run(self) -> RunResult:
        """connect -> localise -> check -> handshake -> fly -> stop; the stop always runs."""
        old = {}
        if self.opt.install_signal_handlers and threading.current_thread() is threading.main_thread():
            def handler(signum: int, _frame: Any) -> None:
                self.request_stop(f"signal {signal.Signals(signum).name}")
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, handler)
        started = False
        try:
            self.connect()
            self.param_session = apply_params(self.links, self.mission.vehicles.params, self.pump,
                                              self.stopped)
            for c in self.param_session.as_events():
                self.event("param_set", int(c.pop("vehicle")), **c)  # type: ignore[call-overload]
            self.check_stall()
            self.localise()
            self.check_initial()
            self.warm_up()
            if self.opt.tlog_path is not None:
                # before anything is armed: a run killed outright still replays (frames, rate,
                # envelopes); replaced, with the flight's events, at the end
                write_sidecar(self, Path(str(self.opt.tlog_path) + ".json"))
            started = True
            self.handshake()
            acc, acc_t, rec, rec_t, ticks, missed = self.fly()
        except BaseException:
            if started:
                self.shutdown(land=False)
            self._restore_params()
            raise
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
            if self._gc_frozen:
                gc.unfreeze()
                self._gc_frozen = False
        land = self.opt.land if self.opt.land is not None else self.mission.flight.end_action == "land"
        self.shutdown(land)
        self._restore_params()
        if missed:
            self.event("missed_ticks", count=missed)
        return self._result(acc, acc_t, rec, rec_t, ticks, missed)

    def _restore_params(self) -> None:
        """The vehicles' parameters as they were before the flight (vehicles.params)."""
        session = getattr(self, "param_session", None)
        if session is None or not session.changes:
            return
        for problem in restore_params(self.links, session, self.pump):
            log.warning("parameters not restored: %s", problem)
            self.event("param_restore_failed", detail=problem)
        self.param_session = None

    def _result(self, acc: MetricsAccumulator, acc_t: MetricsAccumulator | None,
                rec: TrajectoryRecorder, rec_t: TrajectoryRecorder | None, ticks: int,
                missed: int) -> RunResult:
        return run_result(self, acc, acc_t, rec, rec_t, ticks, missed)

    def sidecar(self) -> dict[str, Any]:
        """What a replay needs beyond the .tlog to reproduce every setpoint."""
        assert self.frames is not None
        pe = self.mission.law.position_envelope
        return {
            "format": "gcs-ptpf run 1",
            "mission": self.mission.name,
            "mission_source": self.mission.source,
            "rate": self.rate,
            "gcs_system_id": self.mission.flight.gcs_system_id,
            "sysids": [link.sysid for link in self.links],
            "frames": {"rotations": self.frames.rotations.tolist(), "offsets": self.frames.offsets.tolist()},
            "position_rho0": pe.rho0.tolist(),
            "events": self.events,
        }


_Judge = Judge  # the old private name

#: what other modules and tests import from here (the parts moved to their own modules)
__all__ = [
    "ADSB_ALTITUDE_PRESSURE_QNH", "ADSB_BARO_MARGIN", "ADSB_VALID_ALTITUDE", "ADSB_VALID_COORDS",
    "ADSB_VALID_HEADING", "ADSB_VALID_VELOCITY", "ADSB_VERTICAL_VELOCITY_VALID", "EXIT_ALL_OUT",
    "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_STARTUP", "EXIT_TERMINATED", "EXIT_VEHICLES_LOST", "F32_MAX",
    "GATHER", "PHASE_STEP", "PHASE_TARGET", "LiveRunner", "RunOptions", "RunResult", "TickGrid",
    "VehicleHealth", "_Judge", "_percentiles", "adsb_obstacle", "atomic_write_text", "autopilot_name",
    "exit_code", "percentiles", "write_sidecar",
]
