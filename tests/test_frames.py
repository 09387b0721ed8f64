"""Frames: ENU/NED, WGS-84 geodetic, per-vehicle local frames: gcs_ptpf/frames.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_ptpf.frames import (
    Geodetic,
    VehicleFrames,
    cm_s,
    degE7,
    ecef_from_geodetic,
    enu_from_geodetic,
    enu_from_ned,
    geodetic_from_ecef,
    geodetic_from_enu,
    mm,
    ned_from_enu,
)

ZURICH = Geodetic(47.397742, 8.545594, 488.0)
EQUATOR = Geodetic(0.0, 0.0, 0.0)
# WGS-84, written out again here so the checks do not lean on the module's constants
A = 6378137.0
F = 1 / 298.257223563
B = A * (1 - F)
E2 = F * (2 - F)


# --- ENU <-> NED ------------------------------------------------------------------------


def test_enu_to_ned_hand_values() -> None:
    # east 1, north 2, up 3 -> north 2, east 1, down -3
    np.testing.assert_array_equal(ned_from_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(enu_from_ned([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    # a vehicle 10 m north, 5 m up in NED is (0, 10, 5) in ENU
    np.testing.assert_array_equal(enu_from_ned([10.0, 0.0, -5.0]), [0.0, 10.0, 5.0])


@settings(max_examples=100, deadline=None)
@given(v=st.lists(st.tuples(*[st.floats(-1e6, 1e6)] * 3), min_size=1, max_size=5))
def test_enu_ned_swap_is_an_involution_on_batches(v) -> None:
    x = np.array(v)
    np.testing.assert_array_equal(enu_from_ned(ned_from_enu(x)), x)
    assert ned_from_enu(x[None]).shape == (1, len(v), 3)


# --- geodetic ---------------------------------------------------------------------------


def test_equator_ecef_hand_values() -> None:
    np.testing.assert_allclose(ecef_from_geodetic(0.0, 0.0, 0.0), [A, 0.0, 0.0])
    np.testing.assert_allclose(ecef_from_geodetic(0.0, 90.0, 10.0), [0.0, A + 10, 0.0], atol=1e-9)
    np.testing.assert_allclose(ecef_from_geodetic(90.0, 0.0, 0.0), [0.0, 0.0, B], atol=1e-9)


def _meridian_arc(lat_deg: float, n: int = 200_001) -> float:
    """Meridian arc length from the equator, integrated from the ellipse x = a cos b, z = b sin b
    in its parametric latitude (independent of the module's prime-vertical formula)."""
    beta = math.atan((1 - F) * math.tan(math.radians(lat_deg)))
    bs = np.linspace(0.0, beta, n)
    ds = np.sqrt((A * np.sin(bs)) ** 2 + (B * np.cos(bs)) ** 2)
    return float(np.trapezoid(ds, bs))


def test_first_degree_of_latitude_is_110574_m() -> None:
    arc = _meridian_arc(1.0)
    assert arc == pytest.approx(110574.0, abs=1.0)  # the textbook WGS-84 value
    # the code's point at 1 deg N lies on the ellipse: chord from (a, 0) to (a cos b, b sin b)
    beta = math.atan((1 - F) * math.tan(math.radians(1.0)))
    chord = math.hypot(A * math.cos(beta) - A, B * math.sin(beta))
    enu = enu_from_geodetic(1.0, 0.0, 0.0, EQUATOR)
    assert float(np.linalg.norm(enu)) == pytest.approx(chord, abs=1e-3)
    assert enu[0] == pytest.approx(0.0, abs=1e-6)
    # chord = arc - arc^3 / (24 rho^2) ~ arc - 1.40 m (rho = a (1 - e2), meridian radius)
    assert arc - chord == pytest.approx(arc**3 / (24 * (A * (1 - E2)) ** 2), rel=0.01)


def test_a_point_111_km_north_of_the_origin_is_about_one_degree() -> None:
    # 111.32 km north in the tangent plane at (0, 0, 0): about 111320 / 110574 = 1.0067 deg, and
    # ~ atan(d / rho) with the meridian radius rho = a (1 - e2) = 6335439 m; height above the
    # ellipsoid sqrt(rho^2 + d^2) - rho = 977.9 m (the plane leaves the curved Earth)
    d = 111320.0
    lat, lon, alt = geodetic_from_enu(np.array([0.0, d, 0.0]), EQUATOR)
    rho = A * (1 - E2)
    assert float(lat) == pytest.approx(d / _meridian_arc(1.0), abs=2e-3)
    assert float(lat) == pytest.approx(math.degrees(math.atan(d / rho)), abs=1e-4)
    assert float(lon) == pytest.approx(0.0, abs=1e-12)
    assert float(alt) == pytest.approx(math.hypot(rho, d) - rho, abs=2.0)


@settings(max_examples=150, deadline=None)
@given(e=st.floats(-5000, 5000), n=st.floats(-5000, 5000), u=st.floats(-500, 500),
       lat=st.floats(-80, 80), lon=st.floats(-179, 179))
def test_geodetic_round_trip_below_a_millimetre(e: float, n: float, u: float, lat: float, lon: float) -> None:
    origin = Geodetic(lat, lon, 300.0)
    enu = np.array([e, n, u])
    back = enu_from_geodetic(*geodetic_from_enu(enu, origin), origin)
    assert np.abs(back - enu).max() < 1e-3
    # and the other way round, in angle: 1e-9 deg is 0.1 mm
    lat2, lon2, alt2 = geodetic_from_enu(enu_from_geodetic(lat + 0.01, lon - 0.02, 250.0, origin), origin)
    assert float(lat2) == pytest.approx(lat + 0.01, abs=1e-9)
    assert float(lon2) == pytest.approx(lon - 0.02, abs=1e-9)
    assert float(alt2) == pytest.approx(250.0, abs=1e-3)


def test_ecef_round_trip_at_altitude_and_near_poles() -> None:
    for lat, lon, alt in ((89.9, 10.0, 100.0), (-45.0, -120.0, 10000.0), (0.0, 180.0, -50.0)):
        la, lo, al = geodetic_from_ecef(ecef_from_geodetic(lat, lon, alt))
        assert float(la) == pytest.approx(lat, abs=1e-9)
        assert math.isclose(float(lo) % 360, lon % 360, abs_tol=1e-9)
        assert float(al) == pytest.approx(alt, abs=1e-3)


def test_enu_axes_point_east_north_up() -> None:
    # 0.001 deg of longitude at the equator is a * 1e-3 * pi/180 = 111.32 m east
    enu = enu_from_geodetic(0.0, 0.001, 0.0, EQUATOR)
    assert enu[0] == pytest.approx(A * math.radians(0.001), rel=1e-6)
    assert abs(enu[1]) < 1e-6
    enu_up = enu_from_geodetic(ZURICH.lat, ZURICH.lon, ZURICH.alt + 7.0, ZURICH)
    np.testing.assert_allclose(enu_up, [0.0, 0.0, 7.0], atol=1e-6)


def test_geodetic_validation_and_mavlink_units() -> None:
    with pytest.raises(ValueError, match="latitude"):
        Geodetic(91.0, 0.0)
    with pytest.raises(ValueError, match="longitude"):
        Geodetic(0.0, -180.5)
    with pytest.raises(ValueError, match="altitude"):
        Geodetic(0.0, 0.0, math.nan)
    g = Geodetic.from_mavlink(473977420, 85455940, 488000)
    assert (g.lat, g.lon, g.alt) == pytest.approx((47.397742, 8.545594, 488.0))
    assert g.to_mavlink() == (473977420, 85455940, 488000)
    assert degE7(-12.3456789) == -123456789
    assert mm(1.2346) == 1235
    assert mm(-0.0016) == -2
    assert cm_s(1.26) == 126
    assert cm_s(-3.0) == -300


# --- VehicleFrames ----------------------------------------------------------------------


def _origin_east_of(origin: Geodetic, east: float) -> Geodetic:
    lat, lon, alt = geodetic_from_enu(np.array([east, 0.0, 0.0]), origin)
    return Geodetic(float(lat), float(lon), float(alt))


def test_vehicle_origin_10_m_east_maps_local_zero_to_mission_10_east() -> None:
    vo = _origin_east_of(ZURICH, 10.0)
    frames = VehicleFrames.from_origins([vo, ZURICH], ZURICH)
    out = frames.position_to_mission(np.zeros((2, 3)))
    np.testing.assert_allclose(out, [[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]], atol=1e-3)
    np.testing.assert_allclose(frames.offsets[0], [10.0, 0.0, 0.0], atol=1e-3)
    # 1 m north, 2 m east, 3 m down of that origin: mission ENU (12, 1, -3), to ~3 um
    # (the tangent planes 10 m apart differ by 10 / 6.4e6 rad)
    np.testing.assert_allclose(frames.position_one_to_mission(0, [1.0, 2.0, 3.0]), [12.0, 1.0, -3.0],
                               atol=1e-3)
    np.testing.assert_allclose(frames.position_one_to_mission(1, [1.0, 2.0, 3.0]), [2.0, 1.0, -3.0],
                               atol=1e-12)


def test_frames_of_distant_origins_are_exact() -> None:
    # a vehicle whose EKF origin is 3 km north-east: its local point must land where the
    # geodetic pipeline puts it
    vo = Geodetic(*(float(x) for x in geodetic_from_enu(np.array([2100.0, 2200.0, 15.0]), ZURICH)))
    frames = VehicleFrames.from_origins([vo], ZURICH)
    ned = np.array([[40.0, -25.0, -12.0]])
    lat, lon, alt = geodetic_from_enu(enu_from_ned(ned[0]), vo)
    expected = enu_from_geodetic(lat, lon, alt, ZURICH)
    np.testing.assert_allclose(frames.position_to_mission(ned)[0], expected, atol=1e-3)


def test_offsets_form_is_a_pure_translation_with_axis_swap() -> None:
    frames = VehicleFrames.from_offsets([[5.0, -2.0, 0.0], [0.0, 0.0, 1.0]])
    ned = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    # NED (1, 2, 3) -> ENU (2, 1, -3), plus the offsets
    np.testing.assert_array_equal(frames.position_to_mission(ned), [[7.0, -1.0, -3.0], [2.0, 1.0, -2.0]])
    np.testing.assert_array_equal(frames.vector_to_mission(ned), [[2.0, 1.0, -3.0], [2.0, 1.0, -3.0]])
    assert frames.count == 2
    sub = frames.subset(1)
    np.testing.assert_array_equal(sub.position_to_mission(ned[:1]), [[2.0, 1.0, -2.0]])


@settings(max_examples=60, deadline=None)
@given(pts=st.lists(st.tuples(*[st.floats(-3000, 3000)] * 3), min_size=3, max_size=3),
       origins=st.lists(st.tuples(st.floats(-3000, 3000), st.floats(-3000, 3000), st.floats(-50, 50)),
                        min_size=3, max_size=3))
def test_local_mission_round_trip(pts, origins) -> None:
    vos = [Geodetic(*(float(x) for x in geodetic_from_enu(np.array(o), ZURICH))) for o in origins]
    frames = VehicleFrames.from_origins(vos, ZURICH)
    x = np.array(pts)
    np.testing.assert_allclose(frames.position_to_local(frames.position_to_mission(x)), x, atol=1e-9)
    np.testing.assert_allclose(frames.position_to_mission(frames.position_to_local(x)), x, atol=1e-9)
    np.testing.assert_allclose(frames.vector_to_local(frames.vector_to_mission(x)), x, atol=1e-9)
    for i in range(3):
        np.testing.assert_allclose(frames.position_one_to_mission(i, x[i]),
                                   frames.position_to_mission(x)[i], atol=1e-9)
        np.testing.assert_allclose(frames.vector_one_to_local(i, frames.vector_one_to_mission(i, x[i])),
                                   x[i], atol=1e-9)
    # rotations are proper rotations
    for R in frames.rotations:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_velocities_use_the_rotation_only() -> None:
    vo = _origin_east_of(ZURICH, 10.0)
    frames = VehicleFrames.from_origins([vo], ZURICH)
    np.testing.assert_allclose(frames.vector_to_mission(np.zeros((1, 3))), 0.0, atol=0)
    # 3 m/s north, 1 m/s down -> ENU (0, 3, -1): no offset, only micro-radians of rotation
    v = frames.vector_to_mission(np.array([[3.0, 0.0, 1.0]]))
    np.testing.assert_allclose(v, [[0.0, 3.0, -1.0]], atol=1e-5)
    assert np.linalg.norm(v) == pytest.approx(math.sqrt(10.0), rel=1e-12)
    np.testing.assert_allclose(frames.vector_one_to_mission(0, [3.0, 0.0, 1.0]), v[0], atol=1e-15)


def test_vehicle_frames_validate_shapes() -> None:
    with pytest.raises(ValueError, match="rotations"):
        VehicleFrames(np.eye(3), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="offsets"):
        VehicleFrames(np.tile(np.eye(3), (2, 1, 1)), np.zeros((3, 3)))
