"""The autopilot registry (gcs_ptpf.autopilots): lookup from a HEARTBEAT, typed errors, our
mode and command tables against pymavlink's, and a third autopilot added by one class and one
registry entry, flown through the handshake and the runner's connect."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import pytest
from live_harness import paper, paper_dict
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf import autopilots
from gcs_ptpf.autopilots import (
    ARDUPILOT,
    PX4,
    Autopilot,
    HandshakeError,
    HandshakeFailedError,
    HandshakeResult,
    ModeRequest,
    UnknownAutopilotError,
)
from gcs_ptpf.errors import MissionError, StartupError
from gcs_ptpf.live.runner import LiveRunner, RunOptions
from gcs_ptpf.live.session import RETRIES, CommandStep, VehicleSession
from gcs_ptpf.mavlink import autopilot as cmds
from gcs_ptpf.mavlink.link import Ack, Heartbeat, VehicleLink
from gcs_ptpf.mavlink.modes import mode_name
from gcs_ptpf.mission import parse_mission
from sitl_mock.links import free_port_base

# --- the tables, against pymavlink and the firmware headers ----------------------------------

#: px4_custom_mode.h, written out by hand (the tables this bridge carried before pymavlink's)
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
                8: "FOLLOWME", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
#: ArduCopter/mode.h, the modes this bridge flies or reads
COPTER = {0: "STABILIZE", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 16: "POSHOLD", 17: "BRAKE",
          21: "SMART_RTL", 28: "TURTLE"}


def test_mode_tables_from_pymavlink_match_the_firmware_headers() -> None:
    from gcs_ptpf.autopilots import ardupilot, px4

    assert px4.main_modes() == PX4_MAIN
    assert px4.auto_sub_modes() == PX4_AUTO_SUB
    # what we fill in is exactly what pymavlink lacks (a pymavlink that adds them wins)
    named = {(m, s) for m, s in px4._pymavlink_modes().values()}
    assert not named & set(px4.NAMES_PYMAVLINK_LACKS)
    for number, name in COPTER.items():
        assert ardupilot.copter_modes()[number] == name
    # wherever pymavlink's own PX4 decoder names a mode, ours says the same
    for main in range(1, 11):
        for sub in range(0, 11) if main == 4 else (0,):
            custom = main << 16 | sub << 24
            theirs = mavutil.interpret_px4_mode(0, custom)
            if theirs != "UNKNOWN":
                assert mode_name(12, 2, 0x81, custom) == theirs, (main, sub)


def test_mode_requests_and_ids_are_the_numbers_the_firmware_expects() -> None:
    # DO_SET_MODE params and the heartbeat's custom_mode once active (mavlink-facts.md)
    assert PX4.control_mode() == ModeRequest("OFFBOARD", (1.0, 6.0, 0.0), 6 << 16)
    assert PX4.hold_modes() == (ModeRequest("HOLD", (1.0, 4.0, 3.0), 4 << 16 | 3 << 24),)
    assert PX4.land_mode() == ModeRequest("LAND", (1.0, 4.0, 6.0), 4 << 16 | 6 << 24)
    assert ARDUPILOT.control_mode() == ModeRequest("GUIDED", (1.0, 4.0), 4)
    assert [m.custom_mode for m in ARDUPILOT.stop_modes("loiter", land=True)] == [17, 5, 9]
    assert [m.name for m in ARDUPILOT.stop_modes("position")] == ["BRAKE"]
    assert (PX4.mav_autopilot, ARDUPILOT.mav_autopilot) == (mavlink2.MAV_AUTOPILOT_PX4,
                                                           mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert (cmds.MAV_CMD_NAV_LAND, cmds.MAV_CMD_NAV_TAKEOFF, cmds.MAV_CMD_DO_SET_MODE,
            cmds.MAV_CMD_COMPONENT_ARM_DISARM, cmds.MAV_CMD_SET_MESSAGE_INTERVAL,
            cmds.MAV_CMD_REQUEST_MESSAGE) == (21, 22, 176, 400, 511, 512)
    assert (cmds.MSG_LOCAL_POSITION_NED, cmds.MSG_GPS_GLOBAL_ORIGIN, cmds.MSG_HOME_POSITION,
            cmds.MSG_ADSB_VEHICLE) == (32, 49, 242, 246)
    names = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
             5: "IN_PROGRESS", 6: "CANCELLED"}
    assert {k: cmds.MAV_RESULT_NAMES[k] for k in names} == names
    for k, name in names.items():  # the typed result of each MAV_RESULT carries its name
        r = HandshakeResult.from_mav_result(k)
        assert (r is None) if k == 0 else (r is not None and r.value == name)


# --- registry lookup and typed errors ---------------------------------------------------------


def test_registry_finds_the_autopilot_a_heartbeat_names_and_refuses_others_in_one_line() -> None:
    assert autopilots.for_heartbeat(12) is PX4 and autopilots.for_heartbeat(3) is ARDUPILOT
    assert autopilots.by_name("ardupilot") is ARDUPILOT
    with pytest.raises(UnknownAutopilotError) as exc:
        autopilots.for_heartbeat(0, "vehicle 3 (system 3 on udpin:127.0.0.1:1)")
    e = exc.value
    assert isinstance(e, StartupError) and e.value == 0  # the CLI prints it, exit 2
    msg = str(e)
    assert "\n" not in msg and msg.startswith("vehicle 3 (system 3 on udpin:127.0.0.1:1): ")
    assert "MAV_AUTOPILOT_GENERIC (0)" in msg and "PX4 (12) and ArduPilot (3)" in msg, msg
    with pytest.raises(UnknownAutopilotError, match="unsupported autopilot 'betaflight'"):
        autopilots.by_name("betaflight")


@dataclass
class StubLink:
    """What a session reads and calls of a VehicleLink; every command sent is recorded."""

    autopilot: str = "ardupilot"
    index: int = 0
    sysid: int = 1
    heartbeat: Heartbeat | None = None
    local: Any = None
    acks: dict[int, Ack] = field(default_factory=dict)
    sent: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    answered: int = 0

    def send_command(self, command: int, params: tuple[float, ...]) -> None:
        self.sent.append((command, params))

    def show(self, custom_mode: int, autopilot: int = 3) -> None:
        self.heartbeat = Heartbeat(0.0, autopilot, 2, 0x81, custom_mode, 4)

    def ack_last(self, result: int, t: float) -> None:
        self.acks[self.sent[-1][0]] = Ack(self.sent[-1][0], result, t)

    def accept_new(self, t: float) -> None:
        """ACCEPTED, once, for every command sent since the last call."""
        if len(self.sent) > self.answered:
            self.answered = len(self.sent)
            self.ack_last(0, t)


def test_a_refusal_is_final_a_temporary_rejection_is_retried_and_both_are_typed() -> None:
    link = StubLink()
    step = CommandStep("arm", cmds.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    step.advance(link, 0.0)  # type: ignore[arg-type]
    link.ack_last(2, 0.1)  # DENIED
    step.advance(link, 0.1)  # type: ignore[arg-type]
    assert step.error is not None and step.error.result is HandshakeResult.DENIED
    assert (step.error.origin, str(step.error)) == ("arm", "arm refused: DENIED")
    assert len(link.sent) == 1  # not retried
    # negative control: TEMPORARILY_REJECTED is not final; it is retried until RETRIES are spent
    link, step = StubLink(), CommandStep("arm", cmds.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    t = 0.0
    while step.error is None:
        step.advance(link, t)  # type: ignore[arg-type]
        if link.sent:
            link.ack_last(1, t)
        t += 0.7
    assert len(link.sent) == RETRIES and step.error.result is HandshakeResult.TEMPORARILY_REJECTED
    assert str(step.error) == f"arm failed after {RETRIES} attempts (TEMPORARILY_REJECTED)"
    link, step = StubLink(), CommandStep("arm", cmds.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    t = 0.0
    while step.error is None:  # nobody answers
        step.advance(link, t)  # type: ignore[arg-type]
        t += 0.7
    assert step.error.result is HandshakeResult.NO_ACK and "no COMMAND_ACK" in str(step.error)


def test_a_mode_never_shown_fails_the_session_with_a_typed_error_naming_the_vehicle() -> None:
    link = StubLink(index=1, sysid=7)
    link.show(0)  # STABILIZE
    s = VehicleSession(link, 3.0, 1.0)  # type: ignore[arg-type]
    s.begin_start(0.0)
    assert s.phase == "mode"
    s.advance(0.0, 0.0)
    link.ack_last(0, 0.1)
    s.advance(0.1, 0.0)
    assert s.phase == "confirm"
    s.advance(5.0, 0.0)  # the heartbeat still says STABILIZE after MODE_CONFIRM_TIMEOUT
    assert s.failed and s.error is not None
    assert s.error.result is HandshakeResult.MODE_NOT_CONFIRMED and s.error.vehicle == 2
    assert str(s.error) == "vehicle 2 (system 7): heartbeat does not show GUIDED (mode is STABILIZE)"
    both = HandshakeFailedError([s.error, HandshakeError(HandshakeResult.NO_ACK, "arm", "arm failed",
                                                         3, 9)])
    assert isinstance(both, StartupError) and "\n" not in str(both)
    assert str(both).endswith("; vehicle 3 (system 9): arm failed")


# --- a third autopilot: one class, one registry entry -----------------------------------------

FAKE_VALUE = 4  # MAV_AUTOPILOT_OPENPILOT: a real value no built-in claims


class FakePilot(Autopilot):
    """A made-up firmware: FLY (7) to fly, HOVER (8) to hold, DOWN (9) to land; no stream, no
    take-off; its own offboard-loss parameter."""

    mav_autopilot = FAKE_VALUE
    name = "fakepilot"
    label = "FakePilot"
    start_summary = "arm, FLY"
    stall_params = ("FK_LOSS_T",)
    MODES: ClassVar[dict[int, str]] = {7: "FLY", 8: "HOVER", 9: "DOWN"}

    def mode_name(self, mav_type: int, base_mode: int, custom_mode: int) -> str:
        return self.MODES.get(custom_mode, f"Mode({custom_mode})")

    def _m(self, number: int) -> ModeRequest:
        return ModeRequest(self.MODES[number], (1.0, float(number)), number)

    def control_mode(self) -> ModeRequest:
        return self._m(7)

    def hold_modes(self, hold: str = "position") -> tuple[ModeRequest, ...]:
        return (self._m(8),)

    def land_mode(self) -> ModeRequest:
        return self._m(9)

    def start_steps(self, autopilot_takeoff: bool) -> tuple[str, ...]:
        return ("arm", "mode", "confirm")


@pytest.fixture
def fake() -> Iterator[Autopilot]:
    ap = autopilots.register(FakePilot())
    try:
        yield ap
    finally:
        autopilots.unregister(ap.name)


def test_a_registered_third_autopilot_is_found_parsed_and_flown_through_its_handshake(
        fake: Autopilot) -> None:
    assert autopilots.for_heartbeat(FAKE_VALUE) is fake
    assert mode_name(FAKE_VALUE, 2, 0x81, 8) == "HOVER"  # its own table
    assert "FakePilot (4)" in autopilots.supported()
    d = paper_dict()
    d.setdefault("vehicle", []).append({"number": 2, "autopilot": "fakepilot"})
    d["vehicles"]["params"] = {"fakepilot": {"FK_LOSS_T": 0.5}}
    m = parse_mission(d)
    assert m.vehicles.specs[1].autopilot == "fakepilot"
    assert m.vehicles.params == {"fakepilot": {"FK_LOSS_T": 0.5}}
    # the session runs its steps and its modes: arm, FLY, confirmed; stop: HOVER, DOWN
    link = StubLink(autopilot="fakepilot")
    s = VehicleSession(link, 3.0, 1.0)  # type: ignore[arg-type]
    s.begin_start(0.0)
    t = 0.0
    while not s.ready and not s.failed and t < 10.0:
        s.advance(t, t)
        link.accept_new(t)
        if s.phase == "confirm":
            link.show(7, FAKE_VALUE)
        t += 0.05
    assert s.ready and not s.streams, s.error
    assert link.sent[0] == (cmds.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    assert link.sent[1] == (cmds.MAV_CMD_DO_SET_MODE, (1.0, 7.0))
    s.begin_stop(t, land=True)
    while s.phase not in ("stopped", "failed") and t < 20.0:
        s.advance(t, t)
        link.accept_new(t)
        link.show(9, FAKE_VALUE)
        t += 0.05
    assert s.phase == "stopped", s.error
    assert link.sent[2:] == [(cmds.MAV_CMD_DO_SET_MODE, (1.0, 8.0)), (cmds.MAV_CMD_DO_SET_MODE, (1.0, 9.0))]


def test_an_unregistered_autopilot_is_refused_by_the_mission(fake: Autopilot) -> None:
    """Negative control of the registry entry: the same mission without it is refused."""
    d = paper_dict()
    d.setdefault("vehicle", []).append({"number": 2, "autopilot": "fakepilot"})
    parse_mission(d)
    autopilots.unregister("fakepilot")
    try:
        with pytest.raises(MissionError, match="autopilot"):
            parse_mission(d)
    finally:
        autopilots.register(fake)


def _connect(n_fake: int) -> tuple[LiveRunner, list[VehicleLink]]:
    """Links to the paper mission's vehicles, each sent one heartbeat: the first ``n_fake``
    claim FAKE_VALUE, the others PX4; then the runner's connect."""
    mission = paper(duration=2.0, heartbeat_timeout=3.0)
    n = mission.vehicles.count
    base = free_port_base(n)
    links = [VehicleLink(i, f"udpin:127.0.0.1:{base + i}", i + 1) for i in range(n)]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(n):
            mv = mavlink2.MAVLink(None, srcSystem=i + 1, srcComponent=1)
            ap = FAKE_VALUE if i < n_fake else 12
            tx.sendto(bytes(mv.heartbeat_encode(2, ap, 0x81, 7, 4).pack(mv)), ("127.0.0.1", base + i))
    finally:
        tx.close()
    time.sleep(0.05)
    runner = LiveRunner(mission, links, RunOptions(install_signal_handlers=False))
    return runner, links


@pytest.mark.network
def test_the_runner_connects_to_a_vehicle_of_the_third_autopilot(fake: Autopilot) -> None:
    runner, links = _connect(1)
    try:
        runner.connect()
        assert links[0].autopilot == "fakepilot" and links[0].heartbeat is not None
        assert links[0].heartbeat.mode == "FLY"
        first = next(e for e in runner.events if e["kind"] == "connected")
        assert first["vehicle"] == 1 and first["autopilot"] == "fakepilot"
    finally:
        for link in links:
            link.close()
    # negative control: without the registry entry the same heartbeat is refused, typed
    autopilots.unregister("fakepilot")
    try:
        runner, links = _connect(1)
        try:
            with pytest.raises(UnknownAutopilotError) as exc:
                runner.connect()
            assert exc.value.value == FAKE_VALUE and "vehicle 1 (system 1" in str(exc.value)
        finally:
            for link in links:
                link.close()
    finally:
        autopilots.register(fake)
