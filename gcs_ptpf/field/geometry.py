"""A field boundary: GeoJSON or KML polygons in WGS-84, placed in the mission's ENU frame.

A field is one or more polygons; each polygon's interior rings (holes) are obstacles or
no-spray zones (trees, buildings, ponds). GeoJSON: a ``Polygon``, ``MultiPolygon``, ``Feature``
or ``FeatureCollection`` of them, coordinates ``[lon, lat(, alt)]``. KML: every ``<Polygon>``
with its ``outerBoundaryIs`` and ``innerBoundaryIs`` rings, coordinates ``lon,lat(,alt)``.
The mission frame is the ENU tangent plane at an origin (:func:`gcs_ptpf.frames.enu_from_geodetic`):
over a field of a few hundred metres it is exact to well under a millimetre.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon, Polygon

from gcs_ptpf.errors import UserError
from gcs_ptpf.frames import Geodetic, enu_from_geodetic

#: one polygon as rings of (lon, lat): (exterior, [holes])
LonLatPolygon = tuple[NDArray[np.float64], list[NDArray[np.float64]]]


def load_field(path: str | Path) -> list[LonLatPolygon]:
    """The polygons of a GeoJSON or KML file, as (lon, lat) rings."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{p}: cannot read field file: {exc.strerror or exc}") from exc
    if p.suffix.lower() == ".kml" or text.lstrip().startswith("<"):
        polys = _kml_polygons(text, p)
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise UserError(f"{p}: not valid GeoJSON: {exc}") from exc
        polys = _geojson_polygons(data, p)
    if not polys:
        raise UserError(f"{p}: no Polygon or MultiPolygon in the file")
    return polys


def _ring(coords: Any, where: str) -> NDArray[np.float64]:
    try:
        a = np.asarray(coords, dtype=float)
    except (TypeError, ValueError) as exc:
        raise UserError(f"{where}: a ring must be a list of [lon, lat] positions") from exc
    if a.ndim != 2 or a.shape[1] < 2 or len(a) < 3:
        raise UserError(f"{where}: a ring needs at least 3 [lon, lat] positions")
    a = a[:, :2]
    if not np.all(np.isfinite(a)) or np.any(np.abs(a[:, 0]) > 180) or np.any(np.abs(a[:, 1]) > 90):
        raise UserError(f"{where}: coordinates must be finite [lon, lat] in degrees")
    return a


def _geojson_polygons(data: Any, where: Path) -> list[LonLatPolygon]:
    if not isinstance(data, dict):
        raise UserError(f"{where}: GeoJSON must be an object")
    kind = data.get("type")
    if kind == "FeatureCollection":
        return [p for f in data.get("features", []) for p in _geojson_polygons(f, where)]
    if kind == "Feature":
        geom = data.get("geometry")
        return _geojson_polygons(geom, where) if geom else []
    if kind == "GeometryCollection":
        return [p for g in data.get("geometries", []) for p in _geojson_polygons(g, where)]
    if kind == "Polygon":
        rings = data["coordinates"]
        return [(_ring(rings[0], f"{where}"), [_ring(r, f"{where}") for r in rings[1:]])]
    if kind == "MultiPolygon":
        return [(_ring(rs[0], f"{where}"), [_ring(r, f"{where}") for r in rs[1:]])
                for rs in data["coordinates"]]
    return []  # points, lines: not a field


def _kml_coords(text: str | None, where: Path) -> NDArray[np.float64]:
    pts = [tuple(float(v) for v in tok.split(",")[:2]) for tok in (text or "").split()]
    return _ring(pts, str(where))


def _kml_polygons(text: str, where: Path) -> list[LonLatPolygon]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UserError(f"{where}: not valid KML: {exc}") from exc

    def local(tag: str) -> str:
        return tag.rsplit("}", 1)[-1]

    out: list[LonLatPolygon] = []
    for poly in root.iter():
        if local(poly.tag) != "Polygon":
            continue
        outer: NDArray[np.float64] | None = None
        holes: list[NDArray[np.float64]] = []
        for child in poly:
            name = local(child.tag)
            if name not in ("outerBoundaryIs", "innerBoundaryIs"):
                continue
            coords = next((e.text for e in child.iter() if local(e.tag) == "coordinates"), None)
            ring = _kml_coords(coords, where)
            if name == "outerBoundaryIs":
                outer = ring
            else:
                holes.append(ring)
        if outer is not None:
            out.append((outer, holes))
    return out


def field_centre(polys: list[LonLatPolygon]) -> tuple[float, float]:
    """(lat, lon) of the centre of the polygons' bounding box (a mission origin at the field)."""
    pts = np.vstack([ext for ext, _ in polys])
    lon = 0.5 * (pts[:, 0].min() + pts[:, 0].max())
    lat = 0.5 * (pts[:, 1].min() + pts[:, 1].max())
    return round(float(lat), 7), round(float(lon), 7)


def to_mission_frame(polys: list[LonLatPolygon], origin: Geodetic) -> MultiPolygon:
    """The polygons in the mission frame's (x east, y north), holes kept, made valid."""

    def xy(ring: NDArray[np.float64]) -> NDArray[np.float64]:
        enu = enu_from_geodetic(ring[:, 1], ring[:, 0], np.full(len(ring), origin.alt), origin)
        return enu[:, :2]

    parts = [Polygon(xy(ext), [xy(h) for h in holes]) for ext, holes in polys]
    return as_multipolygon(shapely.union_all([shapely.make_valid(p) for p in parts]))


def as_multipolygon(geom: Any) -> MultiPolygon:
    """The polygonal part of ``geom`` as a MultiPolygon (empty if none)."""
    if isinstance(geom, MultiPolygon):
        return geom
    if isinstance(geom, Polygon):
        return MultiPolygon([geom]) if not geom.is_empty else MultiPolygon()
    polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]
    return MultiPolygon(polys)


def field_from_rings(areas: list[tuple[NDArray[np.float64], list[NDArray[np.float64]]]]
                     ) -> MultiPolygon:
    """A mission-frame field from (exterior, holes) rings of (x, y)."""
    parts = [shapely.make_valid(Polygon(ext, holes)) for ext, holes in areas]
    return as_multipolygon(shapely.union_all(parts))
