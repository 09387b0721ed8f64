"""VehicleLink over real loopback sockets: the fast datagram path means what pymavlink means."""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.mavlink.link import MASK_ACCEL_ONLY, VehicleLink
from sitl_mock.links import free_port_base

pytestmark = pytest.mark.network

SYSID = 3


def _datagrams() -> list[bytes]:
    """What a vehicle (and a few strangers) might send: good, trimmed, foreign, broken, NaN."""
    v = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    other = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)

    def local(t: int, *vals: float) -> bytes:
        return bytes(v.local_position_ned_encode(t, *vals).pack(v))

    hb = bytes(v.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(v))
    att = bytes(v.attitude_encode(20, 0.1, 0.2, 0.3, 0, 0, 0).pack(v))
    corrupt = bytearray(local(40, 1, 2, 3, 0, 0, 0))
    corrupt[14] ^= 0x10
    v.seq = (v.seq + 3) % 256  # three frames lost on the way: a sequence gap of 3
    return [
        hb,
        local(20, 1.0, 2.0, -3.0, 0.5, 0.25, 0.0),  # vz = 0: payload trimmed by MAVLink 2
        att + local(60, 1.5, 2.5, -3.5, 0.0, 0.0, 0.0),  # two frames in one datagram
        bytes(other.local_position_ned_encode(80, 9, 9, 9, 9, 9, 9).pack(other)),  # foreign
        bytes(corrupt),
        b"\x00garbage\xfd\x05",
        local(100, math.nan, 0.0, 0.0, 0.0, 0.0, 1.0),  # NaN: counted bad, state kept
        local(120, 4.0, 5.0, -6.0, 1.0, 1.0, 1.0),
        bytes(v.command_ack_encode(511, 0, 0, 0, 255, 190).pack(v)),
    ]


def _pymavlink_only(link: VehicleLink) -> Any:
    """A datagram handler that gives pymavlink every byte (and drops a cut tail, as UDP must)."""
    def handle(data: bytes) -> tuple[int, bool]:
        got = link._parse(data)
        link._drop_partial()
        return got
    return handle


def _link(port: int, slow: bool) -> tuple[VehicleLink, list[bytes]]:
    recorded: list[bytes] = []
    link = VehicleLink(0, f"udpin:127.0.0.1:{port}", SYSID, recorder=recorded.append)
    if slow:  # pymavlink parses everything, as before the fast path
        link._handle_datagram = _pymavlink_only(link)  # type: ignore[method-assign]
    return link, recorded


def _feed(link: VehicleLink, port: int, datagrams: list[bytes]) -> None:
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in datagrams:
            tx.sendto(d, ("127.0.0.1", port))
            deadline = time.monotonic() + 2.0
            before = link.counters.as_dict()
            while link.counters.as_dict() == before and time.monotonic() < deadline:
                link.poll()
                time.sleep(0.001)
    finally:
        tx.close()


def _observed(link: VehicleLink, recorded: list[bytes]) -> dict[str, Any]:
    loc = link.local
    hb = link.heartbeat
    return {
        "counters": link.counters.as_dict(),
        "local": None if loc is None else (loc.time_boot_ms, loc.position, loc.velocity, loc.seq),
        "heartbeat": None if hb is None else (hb.autopilot, hb.mav_type, hb.base_mode, hb.custom_mode),
        "acks": sorted((a.command, a.result) for a in link.acks.values()),
        "recorded": recorded,
    }


def test_fast_datagram_path_equals_pymavlink_on_the_same_packets() -> None:
    base = free_port_base(2)
    fast, rec_fast = _link(base, slow=False)
    slow, rec_slow = _link(base + 1, slow=True)
    try:
        data = _datagrams()
        _feed(fast, base, data)
        _feed(slow, base + 1, data)
        a, b = _observed(fast, rec_fast), _observed(slow, rec_slow)
        assert a == b
        c = a["counters"]
        # hand count: 7 good frames from our system (heartbeat, attitude, ack, 4 positions of
        # which one NaN), 1 foreign; bad: the corrupt frame, the garbage, its cut-off header
        # and the NaN; the garbage datagram does not swallow the NaN one after it
        assert c["foreign"] == 1 and c["received"] == 7 and c["local_positions"] == 3
        assert c["seq_gaps"] == 3 + 1 and c["bad"] >= 4  # 3 skipped + the corrupt one
        assert a["local"] == (120, (4.0, 5.0, -6.0), (1.0, 1.0, 1.0), 3)
        assert a["heartbeat"] == (12, 2, 0x81, 6 << 16) and a["acks"] == [(511, 0)]
    finally:
        fast.close()
        slow.close()


def test_setpoint_bytes_are_pymavlinks_and_recorded_as_sent() -> None:
    base = free_port_base(1)
    link, recorded = _link(base, slow=False)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    try:
        # the vehicle speaks first (udpin answers whoever delivered our system's packets)
        v = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
        rx.sendto(bytes(v.heartbeat_encode(2, 12, 0, 0, 4).pack(v)), ("127.0.0.1", base))
        deadline = time.monotonic() + 2.0
        while link.heartbeat is None and time.monotonic() < deadline:
            link.poll()
            time.sleep(0.001)
        recorded.clear()
        seq0 = link.codec.seq
        for k in range(3):
            link.send_accel_setpoint(1000 + k, (0.5, -0.25, -1.0 * k))
        ref = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        ref.seq = seq0
        for k in range(3):
            got = rx.recv(512)
            want = ref.set_position_target_local_ned_encode(
                1000 + k, SYSID, 1, 1, MASK_ACCEL_ONLY, 0, 0, 0, 0, 0, 0, 0.5, -0.25, -1.0 * k, 0, 0
            ).pack(ref)
            ref.seq = (ref.seq + 1) % 256
            assert got == bytes(want) and recorded[k] == got
        assert link.codec.seq == (seq0 + 3) % 256 and link.counters.sent == 3
    finally:
        rx.close()
        link.close()


_GOOD = _datagrams()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(
    st.one_of(
        st.binary(max_size=120),
        st.tuples(st.sampled_from(_GOOD), st.integers(0, 200), st.integers(0, 7)).map(
            lambda g: _flip(g[0], g[1], g[2])),
        st.tuples(st.sampled_from(_GOOD), st.integers(1, 60)).map(lambda g: g[0][: g[1]]),
        st.sampled_from(_GOOD),
    ),
    min_size=1, max_size=12,
))
def test_any_datagrams_never_raise_and_mean_what_pymavlink_means(datagrams: list[bytes]) -> None:
    """Fuzz: random bytes, flipped bits and truncations of real frames, good frames, in any
    order: the fast path never raises and leaves every counter and state as pymavlink does."""
    base = free_port_base(2)
    fast, rec_fast = _link(base, slow=False)
    slow, rec_slow = _link(base + 1, slow=True)
    try:
        for d in datagrams:
            fast._handle_datagram(d)
            fast._drop_partial()
            slow._handle_datagram(d)
            slow._drop_partial()
            assert _observed(fast, rec_fast) == _observed(slow, rec_slow)
    finally:
        fast.close()
        slow.close()


def _flip(data: bytes, pos: int, bit: int) -> bytes:
    b = bytearray(data)
    b[pos % len(b)] ^= 1 << bit
    return bytes(b)


def test_every_message_handle_reads_is_decoded_by_pymavlink_on_the_fast_path() -> None:
    """A message ``_handle`` reads fields of must not be skipped by the datagram fast path
    (it would work over TCP and silently not over UDP)."""
    import inspect
    import re

    from gcs_ptpf.mavlink import link as link_module

    names = set(re.findall(r'mtype == "([A-Z_0-9]+)"', inspect.getsource(VehicleLink._handle)))
    names -= {"BAD_DATA", "LOCAL_POSITION_NED"}  # not a message; decoded by the fast path
    assert names and names == set(link_module.PYMAVLINK_TYPES)
    assert {mavlink2.mavlink_map[i].msgname for i in link_module.DECODED_BY_PYMAVLINK} == names


def test_with_a_signing_key_unsigned_frames_are_left_to_pymavlinks_checks() -> None:
    base = free_port_base(1)
    link, _rec = _link(base, slow=False)
    try:
        # a key that only checks (refuses unsigned frames) and does not sign
        link.codec.setup_signing(bytes(range(32)), link_id=1, sign_outgoing=False, allow_unsigned=None)
        _feed(link, base, _datagrams()[1:2])  # an unsigned LOCAL_POSITION_NED
        assert link.local is None and link.counters.local_positions == 0
        assert link.counters.unsigned >= 1  # refused, and counted as unsigned
    finally:
        link.close()
