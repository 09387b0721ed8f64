"""Validation of pymavlink connection strings, before any socket or serial port is opened.

pymavlink treats anything it does not recognise as a serial device name, so a typo such as
``--endpoint 1=garbage`` used to fail with "No module named 'serial'" (or a serial error) instead
of naming the flag. :func:`endpoint_problem` accepts exactly the forms the ground station uses.
"""

from __future__ import annotations

import re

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
