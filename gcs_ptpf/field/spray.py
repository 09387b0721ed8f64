"""The ``[spray]`` section: where spraying is on, and the MAVLink commands that switch it.

Spray state of a vehicle at a sample: **on** when its swath centre (its position, x and y) is
inside the *spray zone* and it is at or above ``min_height``; off otherwise (climbing, turning in
the headland, crossing a concave notch, near a hole). The spray zone is the field grown by
``edge_reach`` across the passes (W/4: a vehicle sprays while at least a quarter of its boom is
over the field, so along an edge parallel to the passes the band left unsprayed is at most W/4
wide and the spray beyond it at most 3W/4) minus its holes grown by the boom's reach: a hole (trees, a
building) is never under the boom. With
``pass_bearing`` (the passes' compass bearing; the planner writes it) a hole grows by
``hole_clearance`` (default W/2 + 0.2 m) to each side *across* the passes only (the Minkowski sum
with the boom, a segment across the track), so a vehicle stops spraying when its boom reaches the
hole's edge, not W/2 before it; without it the hole grows by a disc of that radius. The state is a
pure function of the position, so the simulator's record, a replay of a log and the live loop all derive the
same state from the positions they have (:func:`spray_state`).

```toml
[spray]
swath_m = 6.0                 # swath width of one vehicle (m)
min_height = 1.5              # m: no spraying below (take-off, landing)
pass_bearing = 73.0           # deg: direction of the passes (the boom lies across it)
hole_clearance = 3.2          # m: default swath_m / 2 + 0.2
edge_reach = 1.5              # m: with pass_bearing, default swath_m / 4 (spray while at least a
                              # quarter of the boom is over the field); without, 0 (centre inside)
command = "servo"             # "servo": MAV_CMD_DO_SET_SERVO (183); "relay": DO_SET_RELAY (181)
channel = 9                   # servo output (AUX1 on PX4 = 9 with 8 main outputs) / relay number
pwm_on = 1900
pwm_off = 1100
[[spray.area]]                # the field in the mission frame (x east, y north), one per polygon
exterior = [[x, y], ...]
holes = [[[x, y], ...], ...]  # obstacles / no-spray zones
```
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import MultiPolygon

from gcs_ptpf.config_reader import Section
from gcs_ptpf.field.geometry import field_from_rings

MAV_CMD_DO_SET_RELAY = 181
MAV_CMD_DO_SET_SERVO = 183


@dataclass(frozen=True)
class SpraySpec:
    """A mission's sprayer and field (mission frame)."""

    swath_m: float
    field: MultiPolygon
    zone: MultiPolygon  # where the swath centre may spray: field minus the grown holes
    min_height: float = 1.0
    command: str = "servo"  # "servo" (183) or "relay" (181)
    channel: int = 9
    pwm_on: int = 1900
    pwm_off: int = 1100
    _prepared: Any = field(default=None, repr=False, compare=False)

    @property
    def area_m2(self) -> float:
        return float(self.field.area)

    def geometry(self) -> MultiPolygon:
        """The spray zone, prepared for fast point tests."""
        if self._prepared is None:
            shapely.prepare(self.zone)
            object.__setattr__(self, "_prepared", True)
        return self.zone


def parse_spray(sec: Section) -> SpraySpec:
    """Validate a ``[spray]`` section (see the module doc)."""
    swath = sec.number("swath_m", gt=0)
    min_height = sec.number("min_height", 1.0)
    bearing = sec.number("pass_bearing", None) if sec.has("pass_bearing") else None
    clearance = sec.number("hole_clearance", 0.5 * swath + 0.2, ge=0)
    edge_reach = sec.number("edge_reach", 0.25 * swath if bearing is not None else 0.0, ge=0)
    command = sec.string("command", "servo", ("servo", "relay"))
    channel = sec.integer("channel", 9, minimum=0, maximum=255)
    pwm_on = sec.integer("pwm_on", 1900, minimum=0, maximum=65535)
    pwm_off = sec.integer("pwm_off", 1100, minimum=0, maximum=65535)
    areas = []
    for a in sec.sections("area"):
        ext = a.matrix("exterior", columns=2)
        if len(ext) < 3:
            raise a.fail("exterior", "needs at least 3 [x, y] points")
        holes_raw = a.raw("holes", [])
        if not isinstance(holes_raw, list):
            raise a.fail("holes", "must be a list of rings")
        holes = []
        for i, _ in enumerate(holes_raw):
            h = Section({"ring": holes_raw[i]}, a.where(f"holes[{i}]"), a.source).matrix(
                "ring", columns=2)
            if len(h) < 3:
                raise a.fail(f"holes[{i}]", "needs at least 3 [x, y] points")
            holes.append(h)
        a.finish()
        areas.append((ext, holes))
    if not areas:
        raise sec.fail("area", "is required: at least one [[spray.area]] with an exterior")
    sec.finish()
    geom = field_from_rings(areas)
    if geom.is_empty or geom.area <= 0:
        raise sec.fail("area", "the field has no area")
    zone = spray_zone(geom, clearance, bearing, edge_reach)
    return SpraySpec(swath, geom, zone, min_height, command, channel, pwm_on, pwm_off)


def _sweep(poly: Any, n: NDArray[np.float64]) -> Any:
    """Minkowski sum of a polygon (its exterior) with the segment [-n, n]."""
    from shapely import affinity
    from shapely.geometry import Polygon

    parts = [poly, affinity.translate(poly, *n), affinity.translate(poly, *(-n))]
    c = np.asarray(poly.exterior.coords)
    for a, b in itertools.pairwise(c):  # each edge swept across: a parallelogram
        parts.append(Polygon([a - n, b - n, b + n, a + n]).buffer(0))
    return shapely.union_all(parts)


def spray_zone(field: MultiPolygon, clearance: float, bearing: float | None,
               edge_reach: float = 0.0) -> MultiPolygon:
    """Where the swath centre sprays: the field's exteriors grown by ``edge_reach`` and minus
    its holes grown by ``clearance``, across ``bearing`` (a boom across the passes), or by
    discs without a bearing."""
    from shapely.geometry import Polygon

    from gcs_ptpf.field.geometry import as_multipolygon

    n = None
    if bearing is not None:
        th = np.radians(90.0 - bearing)
        n = np.array([-np.sin(th), np.cos(th)])  # across the passes

    def grow(poly: Any, d: float) -> Any:
        if d <= 0:
            return poly
        return poly.buffer(d) if n is None else _sweep(poly, n * d)

    outer = shapely.union_all([grow(Polygon(p.exterior), edge_reach) for p in field.geoms])
    holes = [grow(Polygon(h), clearance) for p in field.geoms for h in p.interiors]
    if holes:
        outer = outer.difference(shapely.union_all(holes))
    return as_multipolygon(outer)


def spray_state(spec: SpraySpec, P: ArrayLike) -> NDArray[np.bool_]:
    """Spray on per sample and vehicle: positions (..., 3) -> (...) booleans (module doc)."""
    p = np.asarray(P, dtype=float)
    inside = shapely.contains_xy(spec.geometry(), p[..., 0], p[..., 1])
    return np.asarray(inside & (p[..., 2] >= spec.min_height))


def spray_params(spec: SpraySpec, on: bool) -> tuple[int, tuple[float, ...]]:
    """(command id, its 7 params) that switch the sprayer on or off."""
    if spec.command == "relay":
        return MAV_CMD_DO_SET_RELAY, (float(spec.channel), 1.0 if on else 0.0, 0, 0, 0, 0, 0)
    pwm = spec.pwm_on if on else spec.pwm_off
    return MAV_CMD_DO_SET_SERVO, (float(spec.channel), float(pwm), 0, 0, 0, 0, 0)


class CommandLink(Protocol):
    def send_command(self, command: int, params: tuple[float, ...],
                     confirmation: int = 0) -> None: ...


class SprayDriver:
    """Switches each vehicle's sprayer when its spray state changes (and once at the start).

    ``update(links, positions)`` at every tick of the live loop: one COMMAND_LONG per vehicle
    whose state changed (:meth:`gcs_ptpf.mavlink.link.VehicleLink.send_command`, whose ACK the
    link records). ``stop(links)`` switches every sprayer off (end of mission, hold, fault).
    """

    def __init__(self, spec: SpraySpec, count: int) -> None:
        self.spec = spec
        self.state: NDArray[np.bool_] | None = None
        self.count = count
        self.sent = 0

    def update(self, links: Sequence[CommandLink], positions: ArrayLike,
               active: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
        """``active`` (N,): vehicles out of the loop (lost, on hold) are switched off."""
        now = spray_state(self.spec, positions)
        if active is not None:
            now = now & np.asarray(active, dtype=bool)
        for i, link in enumerate(links):
            if self.state is None or bool(now[i]) != bool(self.state[i]):
                link.send_command(*spray_params(self.spec, bool(now[i])))
                self.sent += 1
        self.state = now.copy()
        return now

    def stop(self, links: Sequence[CommandLink]) -> None:
        for link in links:
            link.send_command(*spray_params(self.spec, False))
            self.sent += 1
        self.state = np.zeros(len(links), dtype=bool)
