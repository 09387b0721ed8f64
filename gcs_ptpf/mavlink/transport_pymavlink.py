"""pymavlink as a codec on our transport: the one module that touches a pymavlink object.

pymavlink's ``MAVLink`` class (the dialect's parser, encoder and MAVLink 2 signing) is built
here on a :class:`~gcs_ptpf.mavlink.transport.Transport` instead of on a ``mavfile``: pymavlink
encodes, signs, parses byte streams and decodes what the fast codec (``wire``) leaves it; the
transport carries the bytes. Every attribute of pymavlink's object the ground station relies
on is read or written in this module only, and :data:`PYMAVLINK_API` lists them, so a test holds
the installed pymavlink (inside the range pyproject declares) to them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

import gcs_ptpf.mavlink  # noqa: F401  (selects MAVLink 2 before any pymavlink import)
from gcs_ptpf.mavlink.transport import Transport

#: the dialect every link speaks (ArduPilot's is a superset of common, so PX4's messages too)
DIALECT = mavlink2
#: attributes of pymavlink's MAVLink object this module uses (the version-range test checks them)
PYMAVLINK_API = ("seq", "srcSystem", "srcComponent", "robust_parsing", "signing", "parse_buffer",
                 "send", "buf", "buf_index", "buf_len", "expected_length", "have_prefix_error",
                 "total_packets_sent", "total_bytes_sent")
#: ... and of its signing state
PYMAVLINK_SIGNING_API = ("secret_key", "sign_outgoing", "allow_unsigned_callback", "link_id",
                         "timestamp", "goodsig_count", "badsig_count")
_HEADER_LEN_V1 = 6  # the parser's state at rest expects a MAVLink 1 header + 2


class _Writer:
    """The ``file`` pymavlink writes encoded frames to: the transport."""

    def __init__(self, transport: Transport) -> None:
        self.transport = transport

    def write(self, buf: bytes | bytearray) -> None:
        self.transport.write(bytes(buf))


def _refuse_unsigned(_mav: Any, _msgid: int) -> bool:
    """With a signing key nothing unsigned is taken (pymavlink counts it as a bad signature)."""
    return False


class PymavlinkCodec:
    """pymavlink's parser/encoder for one link, writing through ``transport``."""

    def __init__(self, transport: Transport, source_system: int, source_component: int) -> None:
        self._transport = transport
        self._mav = DIALECT.MAVLink(_Writer(transport), srcSystem=source_system,
                                    srcComponent=source_component)
        self._mav.robust_parsing = True  # garbage is BAD_DATA, never an exception
        #: the sequence number of the next frame sent (a plain attribute: read once per setpoint;
        #: kept equal to pymavlink's by every send here)
        self.seq = 0
        #: outgoing frames are signed (then only pymavlink may encode them)
        self.signs_outgoing = False
        #: a key is set: every frame must go through pymavlink (it refuses unsigned ones)
        self.verifies_signatures = False
        self.mavlink2 = getattr(DIALECT, "WIRE_PROTOCOL_VERSION", "") == "2.0"

    # --- identity and sequence -----------------------------------------------------------

    @property
    def source(self) -> tuple[int, int]:
        """(system id, component id) we send as."""
        return int(self._mav.srcSystem), int(self._mav.srcComponent)


    def write_frame(self, buf: bytes) -> None:
        """Send a frame packed elsewhere (``wire``) with :attr:`seq`, and advance as
        ``MAVLink.send`` does, so both codecs share one sequence (OSError: nothing advanced)."""
        self._transport.write(buf)
        mav = self._mav
        self.seq = mav.seq = (self.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)

    # --- encode --------------------------------------------------------------------------

    def send(self, msg: Any) -> bytes:
        """Pack ``msg`` (a dialect message object, e.g. ``DIALECT.MAVLink_heartbeat_message``),
        signed if signing is on, write it to the transport; the bytes sent. OSError from the
        transport propagates (nothing counted then)."""
        mav = self._mav
        try:
            mav.send(msg)
        finally:
            self.seq = int(mav.seq)
        return bytes(msg.get_msgbuf())

    # --- parse ---------------------------------------------------------------------------

    def parse(self, data: bytes) -> Sequence[Any]:
        """The messages completed by ``data`` (BAD_DATA ones included); may raise on a parser bug."""
        return self._mav.parse_buffer(data) or ()

    def pending(self) -> int:
        """Bytes of an unfinished frame held by the parser."""
        return int(self._mav.buf_len())

    def reset(self) -> None:
        """Forget an unfinished frame (a datagram's cut tail must not splice onto the next)."""
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = _HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    # --- signing -------------------------------------------------------------------------

    def setup_signing(self, key: bytes, link_id: int, sign_outgoing: bool = True,
                      allow_unsigned: Callable[[Any, int], bool] | None = _refuse_unsigned) -> None:
        """MAVLink 2 signing with ``key`` (32 bytes): outgoing frames signed, incoming unsigned,
        badly signed or replayed frames refused (``allow_unsigned`` None: refused too)."""
        s = self._mav.signing
        s.secret_key = bytes(key)
        s.sign_outgoing = sign_outgoing
        s.allow_unsigned_callback = allow_unsigned
        s.link_id = link_id
        self.signs_outgoing = sign_outgoing
        self.verifies_signatures = True
        # pymavlink's setup_signing starts at the current time in 10 us units since 2015
        epoch_offset = 1420070400
        s.timestamp = int((max(time.time(), epoch_offset) - epoch_offset) * 100 * 1000)


    def signature_counts(self) -> tuple[int, int]:
        """(good, bad) signatures seen by pymavlink's checks."""
        s = self._mav.signing
        return int(s.goodsig_count), int(s.badsig_count)
