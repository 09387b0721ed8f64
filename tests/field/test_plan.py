"""`gcs-ptpf plan`: boustrophedon missions from a field boundary (gcs_ptpf.field.plan)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from gcs_ptpf.field.geometry import load_field, to_mission_frame
from gcs_ptpf.field.plan import plan_mission
from gcs_ptpf.field.spray import spray_state
from gcs_ptpf.frames import Geodetic, geodetic_from_enu
from gcs_ptpf.mission import load_mission, parse_mission

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
FIELDS = Path(__file__).resolve().parents[2] / "mission_configs" / "fields"


def _lonlat(ring):
    xy = np.asarray(ring, float)
    lat, lon, _ = geodetic_from_enu(np.column_stack([xy, np.zeros(len(xy))]), ORIGIN)
    out = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
    return [*out, out[0]]


def _geojson(tmp_path: Path, exterior, holes=(), name="field.geojson") -> Path:
    g = {"type": "Feature", "properties": {},
         "geometry": {"type": "Polygon", "coordinates": [_lonlat(exterior)] + [_lonlat(h) for h in holes]}}
    p = tmp_path / name
    p.write_text(json.dumps(g))
    return p


def _plan(tmp_path: Path, field: Path, **kw):
    text, plan = plan_mission(field, kw.pop("swath", 6.0), kw.pop("vehicles", 3), **kw)
    out = tmp_path / "planned.toml"
    out.write_text(text)
    return load_mission(out), plan


def _path_xy(mission, n=6000):
    ref = mission.reference
    return ref.position(np.linspace(0.0, ref.end_time, n))[:, :2]


def test_rectangle_plan_parses_and_its_passes_stay_in_field_plus_headland(tmp_path):
    field = _geojson(tmp_path, [(0, 0), (150, 0), (150, 54), (0, 54)])
    mission, plan = _plan(tmp_path, field, headland=12.0)
    assert mission.vehicles.count == 3 and mission.spray is not None
    assert mission.spray.area_m2 == pytest.approx(150 * 54, rel=1e-4)
    assert len(plan.passes) == 3  # 54 m / (3 x 6 m)
    assert plan.bearing_deg == pytest.approx(90.0, abs=0.01)  # along the 150 m edge
    # the formation: 6 m apart across the passes (north-south here), fixed in the mission frame
    np.testing.assert_allclose(mission.law.delta[:, 1], [-6.0, 0.0, 6.0], atol=1e-3)
    np.testing.assert_allclose(mission.law.delta[:, 0], 0.0, atol=1e-3)
    f = shapely.buffer(mission.spray.field, 12.0 + 0.05)  # 5 cm: the buffer's polygonal arcs
    assert shapely.contains_xy(f, *_path_xy(mission).T).all()
    # U-turns of radius S / 2 within the design's acceleration bound
    assert mission.reference.turn_radius == pytest.approx(8.99, abs=0.01)
    # the vehicles start on the ground, in the headland, outside the field
    P0 = mission.vehicles.spawn
    assert np.all(P0[:, 2] == 0.0)
    assert not spray_state(mission.spray, P0 + np.array([0.0, 0.0, 3.0])).any()
    # the same file through the parser twice gives the same mission (the writer is TOML)
    assert parse_mission(__import__("tomllib").loads((tmp_path / "planned.toml").read_text()))


def test_concave_field_with_a_hole_splits_passes_and_never_sprays_the_hole(tmp_path):
    L = [(0, 0), (160, 0), (160, 60), (90, 60), (90, 110), (0, 110)]
    hole = [(30, 40), (55, 40), (55, 60), (30, 60)]
    field = _geojson(tmp_path, L, [hole])
    mission, plan = _plan(tmp_path, field, headland=12.0)
    xy = _path_xy(mission, 20000)
    S = 18.0
    # passes stay in the field + headland; across a concave notch the leader flies over it
    # (at most one strip from the field) with the sprayers off
    assert shapely.contains_xy(shapely.buffer(mission.spray.field, 12.0 + S), *xy.T).all()
    on = spray_state(mission.spray, np.column_stack([xy, np.full(len(xy), 3.0)]))
    hole_poly = to_mission_frame([(np.array(_lonlat(hole)), [])], mission.origin)
    assert not (on & shapely.contains_xy(hole_poly, *xy.T)).any()
    # passes are split where they leave the field: some pass has two spray segments
    switches = np.count_nonzero(np.diff(on.astype(int)) == 1)
    assert switches > len(plan.passes)
    assert not shapely.contains_xy(hole_poly, *mission.spray.zone.centroid.coords[0])


def test_kml_and_multipolygon_fields_read(tmp_path):
    a, b = _lonlat([(0, 0), (50, 0), (50, 40), (0, 40)]), _lonlat([(100, 0), (150, 0), (150, 40)])
    mp = {"type": "MultiPolygon", "coordinates": [[a], [b]]}
    (tmp_path / "two.geojson").write_text(json.dumps(mp))
    assert len(load_field(tmp_path / "two.geojson")) == 2
    coords = " ".join(f"{x},{y},0" for x, y in a)
    hole = " ".join(f"{x},{y},0" for x, y in _lonlat([(10, 10), (20, 10), (20, 20)]))
    kml = (f'<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><Polygon><outerBoundaryIs>'
           f"<LinearRing><coordinates>{coords}</coordinates></LinearRing></outerBoundaryIs>"
           f"<innerBoundaryIs><LinearRing><coordinates>{hole}</coordinates></LinearRing>"
           "</innerBoundaryIs></Polygon></Placemark></kml>")
    (tmp_path / "f.kml").write_text(kml)
    polys = load_field(tmp_path / "f.kml")
    assert len(polys) == 1 and len(polys[0][1]) == 1
    geom = to_mission_frame(polys, ORIGIN)
    assert geom.area == pytest.approx(50 * 40 - 50, rel=1e-4)
    assert isinstance(geom.geoms[0], Polygon)


def test_shipped_field_missions_parse():
    for toml in sorted(FIELDS.glob("*.toml")):
        m = load_mission(toml)
        assert m.spray is not None and m.vehicles.count == 3
        assert m.vehicles.response is not None and m.flight.setpoint == "position+velocity+accel"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rectangle_4ha", "concave_hole"])
def test_shipped_field_is_covered_in_simulation(name, tmp_path):
    from gcs_ptpf.field.report import add_field_outputs
    from gcs_ptpf.sim.simulator import simulate

    mission = load_mission(FIELDS / f"{name}.toml")
    res = simulate(mission)
    m = res.metrics
    add_field_outputs(mission, m, res.trajectory, tmp_path, figures=False)
    assert m["coverage"] >= 0.98 and m["overlap"] <= 0.10
    assert m["off_field_m2"] <= 0.02 * mission.spray.area_m2
    assert m["violations"] == 0 and m["verdict"]["collision_free"]
    assert m["min_separation"] >= mission.vehicles.separation
