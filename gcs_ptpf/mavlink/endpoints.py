"""Validation of pymavlink connection strings, before any socket or serial port is opened.

pymavlink treats anything it does not recognise as a serial device name, so a typo such as
``--endpoint 1=garbage`` used to fail with "No module named 'serial'" (or a serial error) instead
of naming the flag. :func:`endpoint_problem` accepts exactly the forms the ground station uses.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

#: the forms accepted, as printed in the error message
FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyX[,BAUD], COMn[,BAUD]"

_NET = re.compile(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):(?P<host>[^:\s]*):(?P<port>\d+)$")
_SERIAL = re.compile(r"^(?P<dev>/dev/[^\s,]+|COM\d+)(,(?P<baud>\d+))?$", re.IGNORECASE)


def endpoint_problem(conn: str) -> str | None:
    """``None`` when ``conn`` is an accepted connection string, else why it is not."""
    m = _NET.match(conn)
    if m:
        port = int(m["port"])
        listening = m[1] in ("udpin", "udp", "tcpin")  # port 0: the system picks one
        if not (0 if listening else 1) <= port <= 65535:
            return f"port {port} is not in 1..65535"
        if not m["host"]:
            return "the host is empty"
        return None
    m = _SERIAL.match(conn)
    if m:
        if m["baud"] is not None and int(m["baud"]) <= 0:
            return "the baud rate must be > 0"
        return None
    return f"not a connection string; use one of {FORMS}"


def check_endpoint(conn: str, where: str) -> None:
    """Raise :class:`ValueError` naming ``where`` (the flag or field) if ``conn`` is not accepted."""
    problem = endpoint_problem(conn)
    if problem is not None:
        raise ValueError(f"{where} {conn!r}: {problem}")


# --- system ids: unique per link, not per swarm ---------------------------------------------------

#: MAVLink system ids are 8 bit, 0 is broadcast: a vehicle's id is one of 1..SYSID_MAX
SYSID_MAX = 255


def default_sysid(sysid_base: int, index: int) -> int:
    """The system id of vehicle ``index`` (0-based) by default: ``sysid_base + index``, cycling
    through 1..255 past 255.

    A link (a UDP port, a TCP connection, a serial radio) carries one vehicle, and the ground
    station knows each vehicle by its link: ids need only be unique per link, so vehicles 1 and
    256 may both be system 1. Identical to ``sysid_base + index`` while that is <= 255, and the
    mock's own default (``1 + i % 255``) for ``sysid_base`` 1."""
    return 1 + (sysid_base - 1 + index) % SYSID_MAX


def repeated_on_a_link(sysids: Sequence[int], links: Sequence[str | None]
                       ) -> list[tuple[str, int, list[int]]]:
    """``(link, system id, vehicle indices)`` for every system id used by two or more vehicles
    on the same link (``None``: the vehicle's own link, never shared); empty when each link
    tells its vehicles apart."""
    seen: dict[tuple[str, int], list[int]] = {}
    for i, (sysid, link) in enumerate(zip(sysids, links, strict=True)):
        if link is not None:
            seen.setdefault((link, sysid), []).append(i)
    return [(link, sysid, idx) for (link, sysid), idx in seen.items() if len(idx) > 1]
