"""Building a swarm's parts from its options: per-vehicle values, vehicles, responses, wind.

Pure construction helpers for :class:`~sitl_mock.swarm.MockSwarm`: they check and expand what
the caller gave (one value or one per vehicle) and make the objects; no sockets, no clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.disturbance import Disturbance, make_disturbance
from gcs_ptpf.frames import Geodetic
from sitl_mock.control import ControlBank
from sitl_mock.response import ResponseProfile, default_profile_name, load_profile
from sitl_mock.vehicle import MockVehicle
from sitl_mock.watch import WatchBank

DEFAULT_SPACING = 3.0  # m between default spawn points, along east


@dataclass(frozen=True)
class IdealLimits:
    """The ideal response's limits when no plant is given: a_max 10 m/s^2, no lag."""

    a_max: float = 10.0
    lag: float = 0.0
    ground: bool = True


def per_vehicle(value: Any, count: int, name: str) -> list[Any]:
    """``value`` for every vehicle, or a sequence of exactly ``count`` values."""
    if isinstance(value, str | Path) or not isinstance(value, Sequence | np.ndarray):
        return [value] * count
    values = list(value)
    if len(values) != count:
        raise ValueError(f"{name}: expected {count} values (one per vehicle), got {len(values)}")
    return values


def spawn_points(count: int | None, spawn: ArrayLike | None) -> NDArray[np.float64]:
    """(N, 3) spawn points: the given ones, or ``count`` in a row along east; none underground."""
    if spawn is not None:
        arr = np.asarray(spawn, dtype=float).reshape(-1, 3)
        if count is not None and count != arr.shape[0]:
            raise ValueError(f"count={count} but {arr.shape[0]} spawn points")
    else:
        n = 1 if count is None else int(count)
        arr = np.zeros((n, 3))
        arr[:, 0] = DEFAULT_SPACING * np.arange(n)
    if arr.shape[0] < 1:
        raise ValueError("a swarm needs at least one vehicle")
    arr[:, 2] = np.maximum(arr[:, 2], 0.0)  # nothing starts below the ground
    return arr


def system_ids(count: int, sysids: Sequence[int] | None, sysid_base: int = 1) -> list[int]:
    """One MAVLink system id per vehicle: the given ones, else ``1 + (base - 1 + i) % 255``.

    System ids are 8 bit and need only be unique per link; every vehicle has its own link, so
    past 255 vehicles they repeat (vehicle i and i + 255 share one), as separate SITL instances
    would."""
    if not 1 <= sysid_base <= 255:
        raise ValueError(f"sysid_base must be in 1..255, got {sysid_base}")
    ids = (list(sysids) if sysids is not None
           else [1 + (sysid_base - 1 + i) % 255 for i in range(count)])
    if len(ids) != count or not all(1 <= s <= 255 for s in ids):
        raise ValueError("sysids: one id in 1..255 per vehicle")
    return ids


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


def make_responses(
    response: Any, dialects: Sequence[str], a_max: float, lag: float
) -> list[ResponseProfile]:
    """One response profile per vehicle (``None``: the profile of the autopilot it plays); the
    ideal profile takes the plant limits ``a_max``, ``lag``. Equal specs share one object."""
    if response is None:
        specs: list[Any] = [default_profile_name(d) for d in dialects]
    else:
        specs = per_vehicle(response, len(dialects), "response")
    cache: dict[str, ResponseProfile] = {}
    out = []
    for spec, dialect in zip(specs, dialects, strict=True):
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


def make_swarm_disturbance(
    d: str | Disturbance | None, count: int, params: dict[str, Any], seed: int | None
) -> Disturbance | None:
    """The wind ``d_i(t)`` by name (``none``, ``paper``, ``gusts``) or as given; None: none."""
    if d is None or d == "none":
        return None
    if isinstance(d, Disturbance):
        if type(d).__name__ == "NoDisturbance":
            return None
        if d.count != count:
            raise ValueError(f"disturbance has {d.count} vehicles, swarm has {count}")
        return d
    p = dict(params)
    if d == "gusts":
        p.setdefault("seed", 0 if seed is None else seed)
    return make_disturbance(d, count, **p)
