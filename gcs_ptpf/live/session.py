"""Per-vehicle start-up and shut-down: the autopilot handshakes as small state machines.

Each :class:`VehicleSession` advances one step per control tick and never blocks, so the loop
keeps streaming setpoints to every PX4 vehicle while others arm, switch mode or take off, and a
mixed swarm (PX4 and ArduPilot) starts together. Every command is acknowledged or retried:
``TEMPORARILY_REJECTED`` and timeouts are retried, ``DENIED``/``UNSUPPORTED``/``FAILED`` end the
session with a typed :class:`~gcs_ptpf.autopilots.HandshakeError` (result, origin) whose one
line names the vehicle, the command and the result. The steps and modes are the vehicle's
:class:`~gcs_ptpf.autopilots.Autopilot`'s; this module only runs them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs_ptpf.autopilots import Autopilot, HandshakeError, HandshakeResult, ModeRequest, by_name
from gcs_ptpf.mavlink.autopilot import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_TAKEOFF,
    MAV_RESULT_NAMES,
)
from gcs_ptpf.mavlink.link import VehicleLink

ACK_TIMEOUT = 0.6  # s (wall): MAVSDK uses 0.5 s
RETRIES = 8
MODE_CONFIRM_TIMEOUT = 3.0  # s (wall) for the heartbeat to show a mode after its ACK


@dataclass
class CommandStep:
    """One COMMAND_LONG with ACK checking and retries."""

    name: str
    command: int
    params: tuple[float, ...]
    sent_at: float = -math.inf
    attempts: int = 0
    done: bool = False
    error: HandshakeError | None = None

    def advance(self, link: VehicleLink, now: float) -> None:
        ack = link.acks.get(self.command)
        if ack is not None and ack.time >= self.sent_at:
            link.acks.pop(self.command, None)
            result = HandshakeResult.from_mav_result(ack.result)
            if result is None:  # ACCEPTED
                self.done = True
                return
            if result.final:  # DENIED, UNSUPPORTED, FAILED, CANCELLED
                self.error = HandshakeError(
                    result, self.name, f"{self.name} refused: {MAV_RESULT_NAMES.get(ack.result, ack.result)}")
                return
            if result is HandshakeResult.IN_PROGRESS:  # wait for the final ACK
                self.sent_at = now
                return
        if now - self.sent_at >= ACK_TIMEOUT:
            if self.attempts >= RETRIES:
                what = "no COMMAND_ACK" if ack is None else MAV_RESULT_NAMES.get(ack.result, ack.result)
                last = None if ack is None else HandshakeResult.from_mav_result(ack.result)
                self.error = HandshakeError(last or HandshakeResult.NO_ACK, self.name,
                                            f"{self.name} failed after {self.attempts} attempts ({what})")
                return
            self.attempts += 1
            self.sent_at = now
            link.send_command(self.command, self.params)


@dataclass
class VehicleSession:
    """The handshake of one vehicle: ``steps`` run in order; ``phase`` names the current one."""

    link: VehicleLink
    takeoff_height: float
    stream_before_mode: float
    autopilot_takeoff: bool = False
    hold: str = "position"  # flight.hold: the autopilot's hold modes (Autopilot.hold_modes)
    phase: str = "wait"
    error: HandshakeError | None = None
    _queue: list[str] = field(default_factory=list)
    _cmd: CommandStep | None = None
    _t_phase: float = 0.0
    _stream_since: float | None = None
    stopping: bool = False
    _stop_modes: list[ModeRequest] = field(default_factory=list)

    @property
    def profile(self) -> Autopilot:
        """The vehicle's autopilot (the link's override, else its heartbeat's; see connect)."""
        return by_name(self.link.autopilot or "", f"vehicle {self.link.index + 1} (system {self.link.sysid})")

    @property
    def ready(self) -> bool:
        return self.phase == "ready"

    @property
    def failed(self) -> bool:
        return self.error is not None

    @property
    def streams(self) -> bool:
        """Should the loop stream setpoints to this vehicle now (PX4 needs it before OFFBOARD)?"""
        return self.profile.streams_in(self.phase)

    def begin_start(self, now: float) -> None:
        self._queue = list(self.profile.start_steps(self.autopilot_takeoff))
        self._next(now)

    def begin_stop(self, now: float, land: bool) -> None:
        modes = list(self.profile.stop_modes(self.hold, land))
        self._stop_modes = modes
        # ... each acknowledged, and the last one shown by a heartbeat: "stopped" means the
        # vehicle says it flies that mode, not only that it accepted the command.
        self._queue = [f"stop:{i}" for i in range(len(modes))] + ["stop:confirm"]
        self.stopping = True
        self.error = None
        self._next(now)

    def _next(self, now: float) -> None:
        self._cmd = None
        self._t_phase = now
        if self._queue:
            self.phase = self._queue.pop(0)
        else:
            self.phase = "stopped" if self.stopping else "ready"

    def _mode(self) -> ModeRequest:
        return self.profile.control_mode()

    def _fail(self, error: HandshakeError) -> None:
        self.error = error.for_vehicle(self.link.index + 1, self.link.sysid)
        self.phase = "failed"

    def advance(self, now: float, mission_now: float) -> None:
        """One step; ``now`` is wall time (ACK timeouts), ``mission_now`` vehicle time (streams)."""
        if self.failed or self.phase in ("ready", "stopped", "wait"):
            return
        link = self.link
        hb = link.heartbeat
        ph = self.phase
        if ph == "stream":
            if self._stream_since is None:
                self._stream_since = mission_now
            if mission_now - self._stream_since >= self.stream_before_mode:
                self._next(now)
        elif ph == "arm":
            self._command(now, "arm", MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        elif ph == "mode":
            m = self._mode()
            armed = 128.0 if hb is not None and hb.armed else 0.0
            self._command(now, f"mode {m.name}", MAV_CMD_DO_SET_MODE, (m.params[0] + armed, *m.params[1:]))
        elif ph == "confirm":
            if hb is not None and self.profile.is_active(hb.custom_mode, self._mode()):
                self._next(now)
            elif now - self._t_phase > MODE_CONFIRM_TIMEOUT:
                self._fail(_not_shown(self._mode(), hb.mode if hb else "?", "confirm"))
        elif ph == "takeoff":
            self._command(now, "takeoff", MAV_CMD_NAV_TAKEOFF,
                          (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, self.takeoff_height))
        elif ph == "climb":
            loc = link.local
            if loc is not None and -loc.position[2] >= 0.9 * self.takeoff_height:
                self._next(now)
            elif now - self._t_phase > 60.0:
                self._fail(HandshakeError(HandshakeResult.CLIMB_TIMEOUT, "climb",
                                          f"did not reach {self.takeoff_height} m after take-off"))
        elif ph == "stop:confirm":
            last = self._stop_modes[-1]
            if hb is not None and self.profile.is_active(hb.custom_mode, last):
                self._next(now)
            elif now - self._t_phase > MODE_CONFIRM_TIMEOUT:
                self._fail(_not_shown(last, hb.mode if hb else "?", "stop:confirm"))
        elif ph.startswith("stop:"):
            m = self._stop_modes[int(ph.split(":")[1])]
            self._command(now, f"mode {m.name}", MAV_CMD_DO_SET_MODE, m.params)

    def _command(self, now: float, name: str, command: int, params: tuple[float, ...]) -> None:
        if self._cmd is None:
            self._cmd = CommandStep(name, command, params)
        self._cmd.advance(self.link, now)
        if self._cmd.done:
            self._next(now)
        elif self._cmd.error:
            self._fail(self._cmd.error)


def _not_shown(mode: ModeRequest, shown: str, origin: str) -> HandshakeError:
    return HandshakeError(HandshakeResult.MODE_NOT_CONFIRMED, f"{origin} {mode.name}",
                          f"heartbeat does not show {mode.name} (mode is {shown})")
