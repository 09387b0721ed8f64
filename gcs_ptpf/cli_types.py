"""argparse ``type=`` functions for every numeric flag of every sub-command, in one place.

A bad value becomes argparse's one-line error naming the flag and the rule (``gcs-ptpf check:
error: argument --rate: must be a finite number > 0, got 0``), exit 2, never a traceback
or a silently meaningless run.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return x


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def finite_float(text: str) -> float:
    """Any finite number."""
    return _float(text)


def positive_float(text: str) -> float:
    """A finite number > 0."""
    x = _float(text)
    if not x > 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return x


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    x = _float(text)
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return x


def positive_int(text: str) -> int:
    """An integer >= 1."""
    return int_at_least(1)(text)


def nonnegative_int(text: str) -> int:
    """An integer >= 0."""
    return int_at_least(0)(text)


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An integer >= ``minimum``."""

    def parse(text: str) -> int:
        x = _int(text)
        if x < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {x}")
        return x

    parse.__name__ = f"integer >= {minimum}"
    return parse


def port(text: str) -> int:
    """A UDP/TCP port, 1..65535."""
    x = _int(text)
    if not 0 < x < 65536:
        raise argparse.ArgumentTypeError(f"must be a port 1..65535, got {x}")
    return x


def float_in(lo: float, hi: float) -> Callable[[str], float]:
    """A finite number in [lo, hi]."""

    def parse(text: str) -> float:
        x = _float(text)
        if not lo <= x <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo:g}, {hi:g}], got {text}")
        return x

    parse.__name__ = f"number in [{lo:g}, {hi:g}]"
    return parse


def positive_or_inf(text: str) -> float:
    """A number > 0, ``inf`` allowed (an absent limit, e.g. ``--a-max inf``)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not x > 0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must be a number > 0 (or inf), got {text}")
    return x


def system_id(text: str) -> int:
    """A MAVLink system id, 1..255."""
    x = _int(text)
    if not 1 <= x <= 255:
        raise argparse.ArgumentTypeError(f"must be a MAVLink system id 1..255, got {x}")
    return x


def system_id_list(text: str) -> list[int]:
    """Comma-separated MAVLink system ids."""
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected comma-separated system ids, got {text!r}")
    return [system_id(x) for x in items]
