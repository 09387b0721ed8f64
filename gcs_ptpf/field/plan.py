"""``gcs-ptpf plan FIELD --swath W --vehicles N --out MISSION.toml``: a field job from a boundary.

Geometry (docs/field-jobs.md):

- The field (GeoJSON / KML, WGS-84) is placed in the ENU plane at an origin at the field's
  centre (:mod:`gcs_ptpf.field.geometry`).
- Passes run along the field's longest edge (or ``--angle``, a compass bearing: 0 = north-south
  passes, 90 = east-west). In pass coordinates (u along, v across) the field's v-extent is cut
  into strips of width ``S = N W`` (the formation's swath), centred on the field so that any
  excess hangs over both sides equally.
- Each strip is one pass of the leader reference along its centre line, from ``M`` (headland)
  before the first point of the field inside the strip to ``M`` after its last: a concave
  notch or a hole inside a strip is flown over with the sprayers off (spray on = swath centre
  inside the field minus holes, :mod:`gcs_ptpf.field.spray`).
- Consecutive passes are joined by a U-turn: two 90 degree corners filleted with radius
  ``r = S / 2`` (``PathReference.turn_radius``), a half circle in the headland, at the
  farther of the two strips' ends so that the turn is outside both.
- The formation's offsets are fixed in the mission frame (``delta_i``): the vehicles stand
  ``W`` apart along v, the across-pass axis, centred on the leader's slot. Passes go both ways
  along u, so the same fixed offsets put the vehicles abreast across every pass, in mirrored
  order relative to the direction of travel. Through a U-turn the whole formation translates
  (it does not rotate): every vehicle flies the same half circle shifted by its offset, the
  distances between vehicles stay W, no vehicle crosses another's path at the same time, and
  the outer ones swing up to (N - 1) W / 2 beyond the strip pair, inside the geofence.
- The vehicles stand on the ground at their slots at the first pass's start (outside the
  field, in the headland) and climb to the spray height before the reference starts.
- Every other section (response profile, setpoint mode, gains, envelopes, gusts, check
  platform) comes from a template: by default ``mission_configs/field_lawnmower.toml``, the
  flyable design on the px4 response. Its obstacles are not copied (they belong to its field).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shapely import affinity
from shapely.geometry import MultiPolygon, box

from gcs_ptpf.core.reference import PathReference
from gcs_ptpf.errors import UserError
from gcs_ptpf.field.geometry import field_centre, load_field, to_mission_frame
from gcs_ptpf.frames import Geodetic

TEMPLATE = Path(__file__).resolve().parents[2] / "mission_configs" / "field_lawnmower.toml"
#: the sections a planned mission writes itself; all others are copied from the template
OWN = ("mission", "reference", "formation", "topology", "obstacles", "spray")


@dataclass
class Plan:
    """The planner's geometry in the mission frame."""

    field: MultiPolygon
    origin: Geodetic
    bearing_deg: float  # compass bearing of the passes' +u direction
    along: NDArray[np.float64]  # unit vector along the passes (x, y)
    across: NDArray[np.float64]  # unit vector across (the offsets' axis)
    waypoints: NDArray[np.float64]  # (K, 3)
    passes: list[tuple[NDArray[np.float64], NDArray[np.float64]]]  # (start, end) of each pass
    offsets: NDArray[np.float64]  # (N, 3)
    turn_radius: float
    swath: float
    strip: float
    spacing: float  # neighbouring vehicles (and swaths) this far apart: swath - actual overlap


def longest_edge_angle(field: MultiPolygon) -> float:
    """Angle (rad, from +x counter-clockwise) of the longest edge of the field's exteriors."""
    best, angle = -1.0, 0.0
    for poly in field.geoms:
        pts = np.asarray(poly.exterior.coords)
        d = np.diff(pts, axis=0)
        lengths = np.hypot(d[:, 0], d[:, 1])
        k = int(np.argmax(lengths))
        if lengths[k] > best:
            best, angle = float(lengths[k]), math.atan2(d[k, 1], d[k, 0])
    return angle


def plan_passes(field: MultiPolygon, swath: float, vehicles: int, height: float,
                headland: float | None = None, angle_deg: float | None = None,
                origin: Geodetic | None = None, overlap: float = 0.0) -> Plan:
    """Boustrophedon passes over ``field`` (mission frame): see the module doc.

    ``overlap`` (m) narrows the spacing of neighbouring swaths to ``swath - overlap`` (vehicles
    and passes alike), a margin against the tracking error between two neighbours.
    """
    if swath <= 0 or vehicles < 1 or height <= 0:
        raise UserError("--swath, --vehicles and --height must be positive")
    if not 0 <= overlap < swath:
        raise UserError(f"--overlap must be in [0, swath), got {overlap:g}")
    spacing = swath - overlap  # the widest neighbour spacing allowed; evened out below
    # U-turns: a half circle between passes S apart; 1 cm short of S / 2 so that the two
    # corners' cuts (r each) fit the S-long connecting leg once the waypoints are rounded to 1 mm
    r_nominal = vehicles * spacing / 2.0
    hl = r_nominal + 2.0 if headland is None else float(headland)
    # (S, r and the headland are fixed once the strips are counted, below)
    theta = (math.radians(90.0 - angle_deg) if angle_deg is not None
             else longest_edge_angle(field))
    # +u along the passes; +v across, v = 90 degrees counter-clockwise of u
    along = np.array([math.cos(theta), math.sin(theta)])
    across = np.array([-along[1], along[0]])
    uv = affinity.rotate(field, -theta, origin=(0, 0), use_radians=True)
    umin_all, vmin, umax_all, vmax = uv.bounds
    # as few strips as the spacing allows, then spaced evenly so that the formation's swaths
    # span the field's width exactly: no strip hangs over an edge, the overlap is >= overlap
    n = max(1, math.ceil((vmax - vmin) / (vehicles * spacing) - 1e-3))  # 1 permil: rounding
    spacing = math.floor((vmax - vmin) / (n * vehicles) * 1000) / 1000
    S = vehicles * spacing
    r = round(S / 2.0 - 0.01, 3)
    if hl < r + 0.5:
        raise UserError(f"--headland {hl:g} m: a U-turn of radius {r:g} m (half the pass spacing "
                        f"{S:g} m) needs a headland of at least {r + 0.5:g} m beyond the field")
    v0 = 0.5 * (vmin + vmax) - 0.5 * n * S
    strips: list[tuple[float, float, float]] = []  # (v centre, u min, u max)
    for k in range(n):
        piece = uv.intersection(box(umin_all - 1, v0 + k * S, umax_all + 1, v0 + (k + 1) * S))
        if piece.is_empty or piece.area < 1e-6:
            continue
        b = piece.bounds
        strips.append((v0 + (k + 0.5) * S, b[0], b[2]))
    if not strips:
        raise UserError("the field has no area")
    pts: list[tuple[float, float]] = []
    passes_uv: list[tuple[tuple[float, float], tuple[float, float]]] = []
    start = strips[0][1] - hl
    for j, (vc, lo, hi) in enumerate(strips):
        forward = j % 2 == 0
        if j + 1 < len(strips):
            _, lo2, hi2 = strips[j + 1]
            end = max(hi, hi2) + hl if forward else min(lo, lo2) - hl
        else:
            end = hi + hl if forward else lo - hl
        pts += [(start, vc), (end, vc)]
        passes_uv.append(((start, vc), (end, vc)))
        start = end
    uvp = np.array(pts)
    xy = uvp[:, :1] * along + uvp[:, 1:] * across
    wps = np.round(np.column_stack([xy, np.full(len(xy), height)]), 3)
    # the U-turn corners share a waypoint pair: (end_j, v_j) -> (end_j, v_j+1)
    passes = [(np.asarray(a[0]) * along + a[1] * across, np.asarray(b[0]) * along + b[1] * across)
              for a, b in passes_uv]
    offsets = np.round([np.append((i - 0.5 * (vehicles - 1)) * spacing * across, 0.0)
                        for i in range(vehicles)], 3)
    bearing = (90.0 - math.degrees(theta)) % 360.0
    return Plan(field, origin or Geodetic(0, 0, 0), bearing, along, across, wps, passes, offsets,
                r, swath, S, spacing)


# --- the mission file -------------------------------------------------------------------------


def _num(x: float) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    f = float(x)
    if math.isinf(f):
        return "inf" if f > 0 else "-inf"
    return repr(f + 0.0)  # + 0.0: no "-0.0"


def _value(v: Any) -> str:
    if isinstance(v, bool | int | float):
        return _num(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        if len(v) > 4 and all(isinstance(x, list | tuple) for x in v):
            return "[\n" + "".join(f"  {_value(x)},\n" for x in v) + "]"
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def _table(name: str, d: dict[str, Any], out: list[str], array: bool = False) -> None:
    out.append(f"[[{name}]]" if array else f"[{name}]")
    subs, arrays = [], []
    for k, v in d.items():
        if isinstance(v, dict) and not (name == "flight" and k == "geofence"):
            subs.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        else:
            out.append(f"{k} = {_value(v)}")
    out.append("")
    for k, v in subs:
        _table(f"{name}.{k}", v, out)
    for k, v in arrays:
        for item in v:
            _table(f"{name}.{k}", item, out, array=True)


def to_toml(doc: dict[str, Any], header: str) -> str:
    out = [header.rstrip(), ""]
    for k, v in doc.items():
        if isinstance(v, list):
            for item in v:
                _table(k, item, out, array=True)
        else:
            _table(k, v, out)
    return "\n".join(out).rstrip() + "\n"


def _topology(n: int, template: dict[str, Any]) -> dict[str, Any]:
    """The template's graph when it has N vehicles, else 1 pinned, i <- i-1 and i <- 1."""
    if template.get("vehicles", {}).get("count") == n and "topology" in template:
        return template["topology"]
    edges = [[i, i - 1] for i in range(2, n + 1)] + [[i, 1] for i in range(3, n + 1)]
    return {"edges": edges, "pinned": [1]} if n > 1 else {"kind": "chain"}


def _ring(coords: Any) -> list[list[float]]:
    return [[round(float(x), 2), round(float(y), 2)] for x, y in list(coords)[:-1]]


def plan_mission(field_path: str | Path, swath: float, vehicles: int, *, height: float = 3.0,
                 speed: float | None = None, headland: float | None = None,
                 angle: float | None = None, template: str | Path = TEMPLATE,
                 name: str | None = None, alt: float | None = None, overlap: float = 0.0,
                 command: str = "") -> tuple[str, Plan]:
    """The planned mission's TOML text and its geometry."""
    t_path = Path(template)
    try:
        tpl = tomllib.loads(t_path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"{t_path}: cannot read the template mission: {exc}") from exc
    polys = load_field(field_path)
    lat, lon = field_centre(polys)
    o = tpl.get("mission", {}).get("origin", {})
    origin = Geodetic(lat, lon, float(alt if alt is not None else o.get("alt", 488.0)))
    field = to_mission_frame(polys, origin)
    if field.is_empty:
        raise UserError(f"{field_path}: the field has no area")
    plan = plan_passes(field, swath, vehicles, height, headland, angle, origin, overlap)
    plan.origin = origin
    ref_t = tpl.get("reference", {})
    v = float(speed if speed is not None else ref_t.get("speed", 1.5))
    accel = float(ref_t.get("accel", 0.5))
    start_time = float(ref_t.get("start_time", 4.0))
    # the template's design bounds |ddP_d| by hypot(accel, v^2 / r) of its own path
    t_r = float(ref_t.get("turn_radius", 0.0)) or math.inf
    t_bound = math.hypot(accel, float(ref_t.get("speed", v)) ** 2 / t_r)
    bound = math.hypot(accel, v * v / plan.turn_radius)
    if bound > t_bound * (1 + 1e-9):
        raise UserError(
            f"U-turns of radius {plan.turn_radius:g} m at {v:g} m/s need |ddP_d| up to "
            f"{bound:.3f} m/s^2, above the template's design bound {t_bound:.3f} m/s^2: fly "
            f"slower or widen the formation (more vehicles or a wider swath)")
    from gcs_ptpf.core.reference import PathReference

    ref = PathReference(plan.waypoints, v, accel, plan.turn_radius, 0.0, start_time)
    duration = math.ceil(start_time + ref.duration + 6.0)
    spawn = np.round(plan.waypoints[0] + plan.offsets, 3)
    spawn[:, 2] = 0.0
    # geofence: the field and everything flown (the formation's outer slots), + 5 m
    path_pts = ref.position(np.linspace(0, ref.end_time, 4000))[:, :2]
    swing = np.abs(plan.offsets[:, :2]).max(axis=0)
    lo = np.floor(np.minimum(np.array(field.bounds[:2]), path_pts.min(axis=0) - swing) - 5.0)
    hi = np.ceil(np.maximum(np.array(field.bounds[2:]), path_pts.max(axis=0) + swing) + 5.0)
    z_hi = max(12.0, height + 9.0)

    doc: dict[str, Any] = {}
    area_ha = field.area / 1e4
    holes = sum(len(p.interiors) for p in field.geoms)
    doc["mission"] = {
        "name": name or Path(field_path).stem,
        "description": (f"{vehicles} sprayers, {area_ha:.2f} ha field ({len(field.geoms)} polygon(s),"
                        f" {holes} hole(s)), {len(plan.passes)} passes at {v:g} m/s, swath "
                        f"{swath:g} m"),
        "duration": float(duration),
        "origin": {"lat": origin.lat, "lon": origin.lon, "alt": origin.alt},
    }
    doc["reference"] = {
        "kind": "path", "waypoints": [[float(c) for c in w] for w in plan.waypoints],
        "speed": v, "accel": accel, "turn_radius": plan.turn_radius, "start_speed": 0.0,
        "start_time": start_time,
    }
    for key, val in tpl.items():
        if key in OWN:
            if key == "formation":
                fm = {k: x for k, x in val.items() if k not in ("offsets", "offset_step")}
                doc["formation"] = {"offsets": [[float(c) for c in d] for d in plan.offsets], **fm}
                doc["topology"] = _topology(vehicles, tpl)
            continue
        if key == "vehicles":
            vs = {k: x for k, x in val.items() if k not in ("positions", "spawn")}
            vs["count"] = vehicles
            vs["positions"] = [[float(c) for c in p] for p in spawn]
            doc["vehicles"] = vs
        elif key == "flight":
            doc["flight"] = {**val, "geofence": {"min": [*map(float, lo), -1.0],
                                                 "max": [*map(float, hi), z_hi]}}
        else:
            doc[key] = val
    if "formation" not in doc:
        doc["formation"] = {"offsets": [[float(c) for c in d] for d in plan.offsets]}
        doc["topology"] = _topology(vehicles, tpl)
    doc["spray"] = {
        "swath_m": float(swath), "min_height": round(0.5 * height, 3),
        "pass_bearing": round(plan.bearing_deg, 3), "edge_reach": round(0.25 * swath, 3),
        "hole_clearance": round(0.5 * swath + 0.2, 3), "command": "servo",
        "channel": 9, "pwm_on": 1900, "pwm_off": 1100,
        "area": [{"exterior": _ring(p.exterior.coords),
                  "holes": [_ring(h.coords) for h in p.interiors]} for p in field.geoms],
    }
    header = "\n".join([
        f"# Planned by `gcs-ptpf plan` from {Path(field_path).name}"
        + (f":\n#   {command}" if command else ""),
        f"# Field {area_ha:.3f} ha; {len(plan.passes)} boustrophedon passes on bearing "
        f"{plan.bearing_deg:.1f} deg, {plan.strip:g} m apart ({vehicles} vehicles x {swath:g} m "
        f"swath, {swath - plan.spacing:.3g} m overlap: passes evened out across the field),",
        f"# U-turns of radius {plan.turn_radius:g} m in the headland; the formation's offsets are "
        "fixed in the mission frame",
        "# (across the passes): docs/field-jobs.md. Spray on = swath centre in the [spray] zone: "
        "the area grown",
        "# by the boom's half width across the passes, minus its holes grown by the boom's reach.",
        f"# Every other section is copied from the template {t_path.name} (flyable on the px4 "
        "response).",
    ])
    return to_toml(doc, header), plan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("field", metavar="FIELD", type=Path,
                        help="field boundary: GeoJSON (Polygon/MultiPolygon/Feature(Collection)) "
                             "or KML, WGS-84; holes are obstacles / no-spray zones")
    parser.add_argument("--swath", metavar="W", type=float, required=True,
                        help="swath width of one vehicle (m)")
    parser.add_argument("--vehicles", metavar="N", type=int, required=True,
                        help="vehicles flying abreast (pass spacing N x W)")
    parser.add_argument("--height", metavar="H", type=float, default=3.0,
                        help="spray height (m, default %(default)g)")
    parser.add_argument("--speed", metavar="V", type=float, default=None,
                        help="pass speed (m/s, default: the template's)")
    parser.add_argument("--headland", metavar="M", type=float, default=None,
                        help="turning room beyond the field's edge (m, default N W / 2 + 2)")
    parser.add_argument("--angle", metavar="DEG", type=float, default=None,
                        help="pass bearing, degrees clockwise from north (default: along the "
                             "field's longest edge)")
    parser.add_argument("--overlap", metavar="O", type=float, default=0.0,
                        help="planned overlap of neighbouring swaths (m, default %(default)g): vehicles "
                             "and passes W - O apart, a margin for tracking errors")
    parser.add_argument("--template", metavar="MISSION", type=Path, default=TEMPLATE,
                        help="mission whose other sections are copied (default field_lawnmower.toml)")
    parser.add_argument("--name", default=None, help="mission name (default: the field file's stem)")
    parser.add_argument("--out", metavar="MISSION.toml", type=Path, required=True)


def run(args: argparse.Namespace) -> int:
    from gcs_ptpf.mission import load_mission

    cmd = "gcs-ptpf plan " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2 else ""
    text, plan = plan_mission(args.field, args.swath, args.vehicles, height=args.height,
                              speed=args.speed, headland=args.headland, angle=args.angle,
                              template=args.template, name=args.name, overlap=args.overlap,
                              command=cmd)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    mission = load_mission(args.out)  # what we wrote must parse
    assert isinstance(mission.reference, PathReference) and mission.spray is not None  # planned so
    print(f"planned {args.out}: {mission.description}; {mission.duration:g} s, path "
          f"{mission.reference.length:.0f} m, bearing {plan.bearing_deg:.1f} deg, "
          f"field {mission.spray.area_m2:.0f} m^2")
    return 0
