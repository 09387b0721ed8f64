"""One vehicle's MAVLink link: connection, parsing, latest state, counters, commands.

A :class:`VehicleLink` owns a pymavlink connection (any pymavlink connection string: ``udpin:``,
``udpout:``, ``tcp:``, a serial device ``/dev/ttyUSB0,57600``) for exactly one vehicle. It reads
without blocking, keeps the latest state the control loop needs (heartbeat, LOCAL_POSITION_NED
with the vehicle's time_boot_ms, GPS_GLOBAL_ORIGIN, command ACKs), counts what it drops
(packets from other systems, corrupt packets, sequence gaps), and hands every raw packet it
receives or sends to a recorder (the two-way .tlog). Nothing here knows about the control law.
"""

from __future__ import annotations

import contextlib
import math
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

import gcs_ptpf.mavlink  # noqa: F401  (selects MAVLink 2 before mavutil loads)
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.mavlink.modes import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, is_armed, mode_name
from gcs_ptpf.mavlink.wire import (
    LOCAL_POSITION_NED,
    Frame,
    decode_local_position_ned,
    msgid,
    pack_accel_setpoint,
    pack_setpoint,
    split_datagram,
)

Recorder = Callable[[bytes], None]

#: our component id: MAV_COMP_ID_MISSIONPLANNER, what ground stations use
GCS_COMPONENT = 190
#: acceleration only; the autopilot keeps its heading (what MAVSDK's set_acceleration_ned sends)
MASK_ACCEL_ONLY = 0x0C3F  # 3135
MAV_FRAME_LOCAL_NED = 1
#: the messages :meth:`VehicleLink._handle` reads fields of from pymavlink's decode; every
#: other frame of a datagram is only checked and counted, or (LOCAL_POSITION_NED) decoded by
#: ``wire`` (a test holds this list to the branches of ``_handle``)
PYMAVLINK_TYPES = ("HEARTBEAT", "COMMAND_ACK", "GPS_GLOBAL_ORIGIN", "HOME_POSITION", "STATUSTEXT",
                   "ADSB_VEHICLE", "PARAM_VALUE")
DECODED_BY_PYMAVLINK = frozenset(msgid(name) for name in PYMAVLINK_TYPES)
_HEADER_LEN_V1 = 6  # pymavlink's parser state at rest expects a MAVLink 1 header + 2
#: s between reconnection attempts of a TCP link whose peer closed it
RECONNECT_INTERVAL = 1.0


def _frame_msgid(raw: bytes) -> int:
    """The message id in a MAVLink frame's header (-1 if too short to say)."""
    if len(raw) >= 10 and raw[0] == 0xFD:
        return raw[7] | raw[8] << 8 | raw[9] << 16
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[5]
    return -1


#: MAV_PARAM_TYPE -> struct format of the integer types (a bytewise value holds them in its first bytes)
_PARAM_INT_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def _refuse_unsigned(_mav: Any, _msgid: int) -> bool:
    """With a signing key nothing unsigned is taken (pymavlink counts it in reject_count)."""
    return False


def _header_ids(raw: bytes) -> tuple[int, int, int] | None:
    """(system id, component id, sequence) from a MAVLink frame's header (None if too short)."""
    if len(raw) >= 10 and raw[0] == 0xFD:
        return raw[5], raw[6], raw[4]
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[3], raw[4], raw[2]
    return None


@dataclass
class Heartbeat:
    time: float  # local monotonic receive time
    autopilot: int
    mav_type: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return is_armed(self.base_mode)

    @property
    def mode(self) -> str:
        return mode_name(self.autopilot, self.mav_type, self.base_mode, self.custom_mode)


@dataclass
class LocalState:
    """The latest LOCAL_POSITION_NED: vehicle-local NED position/velocity and its stamps."""

    time_boot_ms: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    received: float  # local monotonic receive time
    seq: int  # count of these messages received


@dataclass
class Ack:
    command: int
    result: int
    time: float


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad: int = 0
    foreign: int = 0
    seq_gaps: int = 0
    local_positions: int = 0
    send_errors: int = 0
    spoofed: int = 0  # valid frames with our vehicle's system id from another address (udpin)
    unsigned: int = 0  # with a signing key: unsigned frames refused
    bad_signature: int = 0  # with a signing key: wrong signatures and replays refused

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class VehicleLink:
    """A MAVLink link to one vehicle (see module doc)."""

    index: int
    endpoint: str
    sysid: int
    gcs_sysid: int = 255
    autopilot_override: str | None = None  # "px4" / "ardupilot" / None (detect)
    recorder: Recorder | None = None
    clock: Callable[[], float] = time.monotonic
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (32 bytes)
    conn: Any = field(init=False, repr=False)
    heartbeat: Heartbeat | None = field(init=False, default=None)
    local: LocalState | None = field(init=False, default=None)
    origin: Geodetic | None = field(init=False, default=None)
    home: Geodetic | None = field(init=False, default=None)
    acks: dict[int, Ack] = field(init=False, default_factory=dict)
    counters: LinkCounters = field(init=False, default_factory=LinkCounters)
    statustext: list[str] = field(init=False, default_factory=list)
    _last_seq: int | None = field(init=False, default=None)
    _rate_t0: float = field(init=False, default=0.0)
    _rate_n0: int = field(init=False, default=0)
    _reconnect_at: float = field(init=False, default=-math.inf)
    _mavlink2: bool = field(init=False, default=False)
    _pinned: tuple[str, int] | None = field(init=False, default=None)
    _pinned_seen: float = field(init=False, default=-math.inf)  # last frame of ours from it
    _quarantine: bool = field(init=False, default=False)  # handling a datagram from elsewhere
    _newcomer_heartbeat: bool = field(init=False, default=False)
    _spoofers: set[tuple[str, int]] = field(init=False, default_factory=set)
    #: wall s the pinned address must be silent before another may take its place (the runner
    #: sets it from flight.telemetry_timeout)
    pin_timeout: float = field(init=False, default=0.5)
    #: (kind, info) of what a test or the runner should hear about: "spoofed", "address_moved"
    on_event: Callable[[str, dict[str, Any]], None] | None = field(init=False, default=None)
    rate_hz: float = field(init=False, default=0.0)
    adsb: dict[int, Any] = field(init=False, default_factory=dict)
    #: a signed frame came from our vehicle while this link has no key (it ignores signatures)
    saw_signed: bool = field(init=False, default=False)
    #: PARAM_VALUE answers: name -> (value as sent, MAV_PARAM_TYPE, receive time); see param()
    params: dict[str, tuple[float, int, float]] = field(init=False, default_factory=dict)
    on_local: Callable[[VehicleLink, LocalState], None] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        try:
            self.conn = mavutil.mavlink_connection(
                self.endpoint, source_system=self.gcs_sysid, source_component=GCS_COMPONENT,
                dialect="ardupilotmega", autoreconnect=True,
            )
        except Exception as exc:  # pymavlink raises bare socket/serial errors
            raise ConnectionError(f"vehicle {self.index + 1}: cannot open {self.endpoint!r}: {exc}") from exc
        self.conn.mav.robust_parsing = True
        dialect = sys.modules[type(self.conn.mav).__module__]
        self._mavlink2 = getattr(dialect, "WIRE_PROTOCOL_VERSION", "") == "2.0"
        self._rate_t0 = self.clock()
        if isinstance(self.conn, mavutil.mavtcp):
            # pymavlink reconnects a TCP link inside recv/write and sleeps reconnect_delay (1 s)
            # between its retries (6): one dead vehicle stalled every read of it, and with it the
            # whole loop, for 6 s (measured: 414 of 564 ticks lost, the others unattended). One
            # immediate attempt, at most every RECONNECT_INTERVAL (see poll).
            self.conn.retries = 0
            self.conn.reconnect_delay = 0.0
        if self.signing_key is not None:
            if len(self.signing_key) != 32 or not self._mavlink2:
                self.close()
                raise ConnectionError(f"vehicle {self.index + 1}: MAVLink 2 signing needs a 32-byte key")
            # Everything sent is signed (pymavlink: the fast wire path is not used, see
            # send_accel_setpoint); every unsigned, badly signed or replayed frame is refused
            # and counted (_parse). One link id per vehicle link.
            self.conn.setup_signing(self.signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=_refuse_unsigned,
                                    link_id=(self.index % 255) + 1)

    # --- I/O -----------------------------------------------------------------------------

    def fileno(self) -> int:
        """The descriptor to wait on (select/poll)."""
        fd = getattr(self.conn, "fd", None)
        if fd is None:
            port = getattr(self.conn, "port", None)
            fd = port.fileno() if port is not None else -1
        return int(fd)

    def poll(self, max_packets: int = 256) -> int:
        """Read and handle everything available now, without blocking; returns messages handled."""
        if getattr(self.conn, "port", True) is None:  # a TCP link whose peer went away
            now = self.clock()
            if now - self._reconnect_at < RECONNECT_INTERVAL:
                return 0
            self._reconnect_at = now
        handled = 0
        server = bool(getattr(self.conn, "udp_server", False))
        datagram = isinstance(self.conn, mavutil.mavudp)
        for _ in range(max_packets):
            addr = None
            try:
                if server:
                    # Read the socket ourselves to know who sent each datagram (see _pin).
                    data, addr = self.conn.port.recvfrom(65535)
                else:
                    data = self.conn.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # e.g. ICMP port unreachable on a udpout link: nothing to read
            if not data:
                break
            if addr is not None and self._pinned is not None and addr != self._pinned:
                handled += self._from_elsewhere(data, addr)
                continue
            if datagram and not self._verifies_signatures():
                # whole frames: framed here (the hot ones), pymavlink for the rest
                n, ours = self._handle_datagram(data)
                self._drop_partial()
            else:  # a byte stream (TCP, serial): pymavlink reassembles frames across reads
                n, ours = self._parse(data)
                if datagram:
                    self._drop_partial()
            handled += n
            if addr is not None and ours:
                self._pin(addr)
                self._pinned_seen = self.clock()
        return handled

    def _from_elsewhere(self, data: bytes, addr: tuple[str, int]) -> int:
        """A datagram from an address other than the pinned one (udpin links).

        Frames of other systems are counted foreign as always. A valid frame with our vehicle's
        system id is counted ``spoofed`` and never believed nor answered: one forged datagram
        must not redirect the setpoint stream. The address moves only when the pinned one has
        been silent longer than ``pin_timeout`` and the newcomer sends a heartbeat (a vehicle
        whose companion computer restarted on another port)."""
        self._quarantine, self._newcomer_heartbeat = True, False
        before = self.counters.spoofed
        try:
            n, _ours = self._parse(data)
            self._drop_partial()
        finally:
            self._quarantine = False
        if self.counters.spoofed > before and addr not in self._spoofers:
            self._spoofers.add(addr)
            self._emit("spoofed", address=f"{addr[0]}:{addr[1]}", pinned=self._pinned_name())
        silent = self.clock() - self._pinned_seen
        if self._newcomer_heartbeat and silent > self.pin_timeout:
            old = self._pinned_name()
            self._pinned = None
            self._pin(addr)
            self._pinned_seen = self.clock()
            self._spoofers.discard(addr)
            self._emit("address_moved", address=f"{addr[0]}:{addr[1]}", previous=old,
                       silent_s=round(silent, 3))
        return n

    def _pinned_name(self) -> str | None:
        return None if self._pinned is None else f"{self._pinned[0]}:{self._pinned[1]}"

    @property
    def pinned_address(self) -> str | None:
        """udpin: "host:port" the vehicle speaks from, every send goes to (None elsewhere)."""
        return self._pinned_name()

    def _emit(self, kind: str, **info: Any) -> None:
        if self.on_event is not None:
            with contextlib.suppress(Exception):  # a reporting hook must never stop the loop
                self.on_event(kind, info)

    def _parse(self, data: bytes) -> tuple[int, bool]:
        """pymavlink parses ``data``; (messages handled, any from our vehicle)."""
        try:
            msgs = self.conn.mav.parse_buffer(data)
        except Exception:  # a parser error must never stop the loop
            self.counters.bad += 1
            return 0, False
        ours = False
        n = 0
        for msg in msgs or ():
            n += 1
            ours = self._handle(msg) or ours
        return n, ours

    def _verifies_signatures(self) -> bool:
        """A signing key is set: pymavlink must see every frame (it refuses unsigned ones)."""
        return getattr(getattr(self.conn.mav, "signing", None), "secret_key", None) is not None

    def _drop_partial(self) -> None:
        """A frame cut short at the end of a datagram is garbage, never the start of the next
        datagram (UDP carries whole frames): pymavlink would splice the two, and a truncated
        packet would swallow the good one after it. Count it bad and forget it."""
        mav = self.conn.mav
        if mav.buf_len():
            self.counters.bad += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = _HEADER_LEN_V1 + 2
            mav.have_prefix_error = False

    def _handle_datagram(self, data: bytes) -> tuple[int, bool]:
        """The hot frames (telemetry the loop reads or ignores) checked and decoded in
        :mod:`~gcs_ptpf.mavlink.wire`; the others, and anything malformed, by pymavlink."""
        n = 0
        ours = False
        for f in split_datagram(data):
            if isinstance(f, bytes):
                k, o = self._parse(f)
            elif f.msgid in DECODED_BY_PYMAVLINK:
                k, o = self._parse(f.raw)
            else:
                k, o = 1, self._handle_frame(f)
            n += k
            ours = ours or o
        return n, ours

    def _pin(self, addr: tuple[str, int]) -> None:
        """Send only to the address our vehicle speaks from.

        pymavlink's ``udpin`` link adds every sender to its client list and writes to all of
        them: a foreign system talking to our port would receive every setpoint and command.
        The link answers the address that last delivered a message from the expected system.
        """
        clients = self.conn.clients
        if addr == self._pinned and len(clients) == 1 and addr in clients:
            return  # the usual case, once per datagram: no set built
        if clients != {addr}:
            clients.clear()
            clients.add(addr)
            self.conn.clients_last_alive[addr] = time.time()
        self._pinned = addr

    def _account(self, raw: bytes, src: int, comp: int, seq: int) -> bool:
        """Record a received frame and count it; True if it is from our vehicle's system."""
        if self._quarantine and src == self.sysid:
            # our system id from an address that is not our vehicle's: counted, not recorded
            # (a replay of the .tlog, which has no addresses, would take it for the vehicle's)
            self.counters.spoofed += 1
            if _frame_msgid(raw) == 0 and comp == 1:
                self._newcomer_heartbeat = True
            return False
        if self.recorder is not None:
            self.recorder(raw)
        if src != self.sysid:
            self.counters.foreign += 1
            return False
        self.counters.received += 1
        if comp == 1:
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) % 256
                if 0 < gap < 128:
                    self.counters.seq_gaps += gap
            self._last_seq = seq
        return True

    def _on_local(self, time_boot_ms: int, position: tuple[float, float, float],
                  velocity: tuple[float, float, float], now: float) -> None:
        """A LOCAL_POSITION_NED: the latest state (a non-finite one is counted bad, not kept)."""
        if not all(map(math.isfinite, position + velocity)):
            self.counters.bad += 1
            return
        self.counters.local_positions += 1
        self.local = LocalState(time_boot_ms, position, velocity, now, self.counters.local_positions)
        if now - self._rate_t0 >= 1.0:
            self.rate_hz = (self.counters.local_positions - self._rate_n0) / (now - self._rate_t0)
            self._rate_t0, self._rate_n0 = now, self.counters.local_positions
        if self.on_local is not None:
            self.on_local(self, self.local)

    def _handle_frame(self, f: Frame) -> bool:
        """A frame framed and CRC-checked by :func:`split_datagram` (see DECODED_BY_PYMAVLINK)."""
        if not self._account(f.raw, f.sysid, f.compid, f.seq):
            return False
        if f.msgid == LOCAL_POSITION_NED.msgid:
            t, pos, vel = decode_local_position_ned(f.payload)
            self._on_local(t, pos, vel, self.clock())
        return True

    def _handle(self, msg: Any) -> bool:
        """Handle one message; True if it came from our vehicle's system."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")):  # refused by the signing key
                raw = bytes(getattr(msg, "data", b"") or b"")
                if len(raw) > 2 and raw[0] == 0xFD and raw[2] & 0x01:
                    self.counters.bad_signature += 1  # a wrong key, or a replay
                else:
                    self.counters.unsigned += 1
            else:
                self.counters.bad += 1
            return False
        raw = bytes(msg.get_msgbuf())
        # From the frame's own header: pymavlink gives a message id its dialect does not know
        # (PX4 v1.14 sends 8, 380, 410, 411) system, component and sequence 0, which counted
        # our own vehicle's frames as foreign.
        ids = _header_ids(raw)
        src, comp, seq = ids if ids is not None else (msg.get_srcSystem(), msg.get_srcComponent(),
                                                      msg.get_seq())
        if not self._account(raw, src, comp, seq):
            return False
        if self.signing_key is None and len(raw) > 2 and raw[0] == 0xFD and raw[2] & 0x01:
            self.saw_signed = True  # the vehicle signs: it will refuse our unsigned commands
        now = self.clock()
        if mtype == "LOCAL_POSITION_NED":
            self._on_local(int(msg.time_boot_ms), (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), now)
        elif mtype == "HEARTBEAT":
            if msg.get_srcComponent() != 1 and (
                    self.heartbeat is not None
                    or msg.autopilot not in (MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_ARDUPILOTMEGA)):
                return True  # a camera, gimbal or companion: not the autopilot
            if msg.autopilot == 8:  # MAV_AUTOPILOT_INVALID: another GCS or a companion computer
                return True
            self.heartbeat = Heartbeat(now, msg.autopilot, msg.type, msg.base_mode, msg.custom_mode,
                                       msg.system_status)
        elif mtype == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self.gcs_sysid):
                self.acks[msg.command] = Ack(msg.command, msg.result, now)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            try:
                self.origin = Geodetic.from_mavlink(msg.latitude, msg.longitude, msg.altitude)
            except ValueError:
                self.counters.bad += 1
        elif mtype == "HOME_POSITION":
            try:
                self.home = Geodetic.from_mavlink(msg.latitude, msg.longitude, msg.altitude)
            except ValueError:
                self.counters.bad += 1
        elif mtype == "STATUSTEXT":
            self.statustext.append(str(msg.text))
            del self.statustext[:-20]
        elif mtype == "ADSB_VEHICLE":
            self.adsb[msg.ICAO_address] = (now, msg)
        elif mtype == "PARAM_VALUE":
            pid = msg.param_id
            name = pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)
            self.params[name.rstrip("\0")] = (float(msg.param_value), int(msg.param_type), now)
        return True

    def _send(self, msg: Any) -> None:
        try:
            self.conn.mav.send(msg)
        except OSError:  # a dead TCP peer or serial port: the watchdog reports the vehicle lost
            self.counters.send_errors += 1
            return
        self.counters.sent += 1
        if self.recorder is not None:
            self.recorder(bytes(msg.get_msgbuf()))

    def _write(self, buf: bytes) -> None:
        """Send a frame packed here with the link's sequence number, as ``mav.send`` does."""
        mav = self.conn.mav
        try:
            if self._pinned is not None:  # a udpin link answering its one vehicle: just send
                self.conn.port.sendto(buf, self._pinned)
            else:
                self.conn.write(buf)
        except OSError:
            self.counters.send_errors += 1
            return
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        self.counters.sent += 1
        if self.recorder is not None:
            self.recorder(buf)

    # --- identity --------------------------------------------------------------------------

    @property
    def autopilot(self) -> str | None:
        """'px4' or 'ardupilot': the override, else what the heartbeat says (None until one)."""
        if self.autopilot_override:
            return self.autopilot_override
        if self.heartbeat is None:
            return None
        if self.heartbeat.autopilot == MAV_AUTOPILOT_PX4:
            return "px4"
        if self.heartbeat.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return "ardupilot"
        return f"autopilot {self.heartbeat.autopilot}"

    def heartbeat_age(self) -> float:
        return math.inf if self.heartbeat is None else self.clock() - self.heartbeat.time

    # --- sending ---------------------------------------------------------------------------

    def send_heartbeat(self) -> None:
        """A GCS heartbeat (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID): PX4 and ArduPilot want one."""
        self._send(self.conn.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def send_accel_setpoint(self, time_boot_ms: int, accel_ned: tuple[float, float, float]) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, acceleration only, in the vehicle's LOCAL_NED frame."""
        mav = self.conn.mav
        if not self._mavlink2 or mav.signing.sign_outgoing:
            ax, ay, az = accel_ned
            self._send(mav.set_position_target_local_ned_encode(
                time_boot_ms & 0xFFFFFFFF, self.sysid, 1, MAV_FRAME_LOCAL_NED, MASK_ACCEL_ONLY,
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ax, ay, az, 0.0, 0.0))
            return
        # the loop's one message per vehicle and tick: packed by ``wire``, as pymavlink would
        ax, ay, az = accel_ned
        self._write(pack_accel_setpoint(mav.seq, mav.srcSystem, mav.srcComponent, self.sysid,
                                        time_boot_ms, MAV_FRAME_LOCAL_NED, MASK_ACCEL_ONLY,
                                        ax, ay, az))

    def send_setpoint(self, time_boot_ms: int, type_mask: int, pos_ned: tuple[float, float, float],
                      vel_ned: tuple[float, float, float], accel_ned: tuple[float, float, float]) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with the fields ``type_mask`` enables (3135 acceleration
        only, 3079 velocity + acceleration, 3072 position + velocity + acceleration)."""
        if type_mask == MASK_ACCEL_ONLY:
            self.send_accel_setpoint(time_boot_ms, accel_ned)
            return
        mav = self.conn.mav
        if not self._mavlink2 or mav.signing.sign_outgoing:
            self._send(mav.set_position_target_local_ned_encode(
                time_boot_ms & 0xFFFFFFFF, self.sysid, 1, MAV_FRAME_LOCAL_NED, type_mask,
                *pos_ned, *vel_ned, *accel_ned, 0.0, 0.0))
            return
        self._write(pack_setpoint(mav.seq, mav.srcSystem, mav.srcComponent, self.sysid, time_boot_ms,
                                  MAV_FRAME_LOCAL_NED, type_mask, pos_ned, vel_ned, accel_ned))

    def send_command(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        """COMMAND_LONG to the autopilot; the ACK lands in :attr:`acks`."""
        p = (list(params) + [0.0] * 7)[:7]
        self.acks.pop(command, None)
        self._send(self.conn.mav.command_long_encode(self.sysid, 1, command, confirmation, *p))

    def send_set_mode(self, custom_mode: int) -> None:
        """SET_MODE (id 11), which ArduPilot also accepts; PX4 prefers MAV_CMD_DO_SET_MODE."""
        self._send(self.conn.mav.set_mode_encode(self.sysid, 1, custom_mode))

    def request_interval(self, message_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): ``message_id`` at ``rate_hz``."""
        self.send_command(511, (float(message_id), 1e6 / rate_hz if rate_hz > 0 else -1.0))

    def request_message(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE (512): send ``message_id`` once."""
        self.send_command(512, (float(message_id),))

    def set_param(self, name: str, value: float, param_type: int) -> None:
        """PARAM_SET of ``name``; the vehicle answers with PARAM_VALUE (see :meth:`param`).

        PX4 carries integer types bytewise in the float (MAVLink's PARAM_VALUE convention);
        ArduPilot takes the value as a float whatever its type.
        """
        v = float(value)
        if self.autopilot == "px4" and param_type in _PARAM_INT_TYPES:
            v = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        self._send(self.conn.mav.param_set_encode(self.sysid, 1, name.encode("ascii"), v, param_type))

    def request_param(self, name: str) -> None:
        """PARAM_REQUEST_READ of ``name``; the answer lands in :attr:`params` (see :meth:`param`)."""
        self._send(self.conn.mav.param_request_read_encode(self.sysid, 1, name.encode("ascii"), -1))

    def param(self, name: str) -> float | None:
        """Parameter ``name`` as a number, once a PARAM_VALUE brought it: PX4 sends integer types
        bytewise (the int bits in the float), ArduPilot casts them (its value is the number)."""
        got = self.params.get(name)
        if got is None:
            return None
        value, kind, _t = got
        if self.autopilot == "px4" and kind in _PARAM_INT_TYPES:
            fmt = _PARAM_INT_TYPES[kind]
            raw = struct.pack("<f", value)
            return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])
        return value

    def close(self) -> None:
        with contextlib.suppress(Exception):  # closed twice, a dead serial port: nothing to do
            self.conn.close()
