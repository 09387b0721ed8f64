"""Coverage from flown tracks (gcs_ptpf.field.coverage) and the spray state (field.spray)."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from gcs_ptpf.config_reader import Section
from gcs_ptpf.field.coverage import compute_coverage
from gcs_ptpf.field.geometry import as_multipolygon
from gcs_ptpf.field.spray import (
    MAV_CMD_DO_SET_RELAY,
    MAV_CMD_DO_SET_SERVO,
    SprayDriver,
    parse_spray,
    spray_state,
)


def _pass(x0: float, x1: float, y: float, step: float = 0.03, z: float = 3.0) -> np.ndarray:
    """One straight pass along x at height z: (K, 1, 3)."""
    x = np.arange(x0, x1 + step / 2, step)
    P = np.zeros((len(x), 1, 3))
    P[:, 0, 0], P[:, 0, 1], P[:, 0, 2] = x, y, z
    return P


def _spec(exterior, holes=(), **extra):
    data = {"swath_m": 6.0, "area": [{"exterior": [list(p) for p in exterior],
                                      "holes": [[list(p) for p in h] for h in holes]}], **extra}
    return parse_spray(Section(data, "spray", "<test>"))


def test_one_straight_pass_over_a_rectangle_sprays_exactly_length_times_swath():
    field = as_multipolygon(box(0, 0, 100, 20))
    P = _pass(-10, 110, 10.0)
    on = (P[..., 0] >= 0) & (P[..., 0] <= 100)  # spray on over the field only
    m = compute_coverage(field, 6.0, P, on).metrics
    assert m["sprayed_field_m2"] == pytest.approx(100 * 6, abs=1e-6)
    assert m["coverage"] == pytest.approx(0.3, abs=1e-9)
    assert m["overlap"] == 0.0
    assert m["off_field_m2"] == pytest.approx(0.0, abs=1e-9)
    # the missed parts: two 7 m x 100 m bands either side of the swath
    assert m["largest_gap_m2"] == pytest.approx(700.0, abs=1e-6)
    # spraying all the way: the 10 m run-in and run-out are off the field, 2 x 10 x 6 m^2
    m = compute_coverage(field, 6.0, P, np.ones_like(on)).metrics
    assert m["off_field_m2"] == pytest.approx(120.0, abs=1e-6)


def test_a_gap_left_on_purpose_is_found_with_its_area():
    field = as_multipolygon(box(0, 0, 100, 13))
    P = np.concatenate([_pass(0, 100, 3.0), _pass(0, 100, 10.0)], axis=1)  # swaths [0,6], [7,13]
    on = np.ones(P.shape[:2], dtype=bool)
    m = compute_coverage(field, 6.0, P, on).metrics
    assert m["largest_gap_m2"] == pytest.approx(100.0, abs=0.2 * 100)  # 1 m x 100 m, +- a cell row
    assert m["coverage"] == pytest.approx(1200 / 1300, abs=0.01)
    assert m["overlap"] == 0.0


def test_consecutive_samples_are_not_overlap_but_two_passes_are():
    field = as_multipolygon(box(0, 0, 100, 12))
    one = _pass(0, 100, 6.0, step=0.01)  # dense samples of one run: no overlap
    m = compute_coverage(field, 6.0, one, np.ones(one.shape[:2], bool)).metrics
    assert m["overlap"] == 0.0
    # two runs 4 m apart: a 2 m x 100 m band sprayed twice
    two = np.concatenate([_pass(0, 100, 4.0), _pass(0, 100, 8.0)], axis=1)
    m = compute_coverage(field, 6.0, two, np.ones(two.shape[:2], bool)).metrics
    assert m["overlap"] * 1200 == pytest.approx(200.0, abs=0.2 * 100)


def test_a_hole_is_never_sprayed():
    ext = [(0, 0), (100, 0), (100, 30), (0, 30)]
    hole = [(40, 8), (60, 10), (58, 22), (42, 20)]
    spec = _spec(ext, [hole], pass_bearing=90.0)  # passes along +x (east)
    P = np.concatenate([_pass(-10, 110, y) for y in (3.0, 9.0, 15.0, 21.0, 27.0)], axis=1)
    on = spray_state(spec, P)
    cov = compute_coverage(spec.field, 6.0, P, on)
    xs = cov.x0 + (np.arange(cov.count.shape[1]) + 0.5) * cov.cell
    ys = cov.y0 + (np.arange(cov.count.shape[0]) + 0.5) * cov.cell
    import shapely

    X, Y = np.meshgrid(xs, ys)
    in_hole = shapely.contains_xy(Polygon(hole), X, Y)
    assert in_hole.sum() > 5000
    assert cov.count[in_hole].max() == 0
    assert cov.metrics["coverage"] > 0.85  # only the swaths whose boom reaches the hole stop


def test_spray_state_needs_height_and_the_field():
    spec = _spec([(0, 0), (10, 0), (10, 10), (0, 10)], min_height=1.0)
    P = np.array([[5, 5, 3.0], [5, 5, 0.5], [15, 5, 3.0]])
    assert spray_state(spec, P).tolist() == [True, False, False]


def test_rasterising_10_ha_at_0_2_m_counts_every_pass():
    """10 ha at 0.2 m cells (2.5 million cells): the exact covered fraction of 52 passes.
    How fast it is goes in benchmarks, not here (no wall-clock limits in tests)."""
    side = 316.0
    field = as_multipolygon(box(0, 0, side, side))
    tracks = []
    for k in range(int(side / 6)):
        x = np.arange(0, side, 0.03)
        tracks.append(_pass(x[0], x[-1], 3 + 6 * k)[:: 1 if k % 2 == 0 else -1])
    P = np.concatenate(tracks, axis=0)
    on = np.ones(P.shape[:2], bool)
    on[np.cumsum([len(t) for t in tracks])[:-1]] = False  # one run per pass
    m = compute_coverage(field, 6.0, P, on, cell=0.2).metrics
    assert m["coverage"] == pytest.approx(52 * 6 / side, abs=1e-3)


class FakeLink:
    def __init__(self) -> None:
        self.sent: list[tuple[int, tuple[float, ...]]] = []

    def send_command(self, command, params, confirmation=0):
        self.sent.append((command, params))


def test_spray_driver_sends_do_set_servo_on_changes_only():
    spec = _spec([(0, 0), (10, 0), (10, 10), (0, 10)], channel=10, pwm_on=2000, pwm_off=1000)
    links = [FakeLink(), FakeLink()]
    drv = SprayDriver(spec, 2)
    drv.update(links, [[5, 5, 3], [-5, 5, 3]])  # first tick: every vehicle told its state
    drv.update(links, [[6, 5, 3], [-4, 5, 3]])  # nothing changed
    drv.update(links, [[11, 5, 3], [1, 5, 3]])  # both switch
    drv.stop(links)
    assert links[0].sent == [(MAV_CMD_DO_SET_SERVO, (10.0, 2000.0, 0, 0, 0, 0, 0)),
                             (MAV_CMD_DO_SET_SERVO, (10.0, 1000.0, 0, 0, 0, 0, 0)),
                             (MAV_CMD_DO_SET_SERVO, (10.0, 1000.0, 0, 0, 0, 0, 0))]
    assert [p[1] for _, p in links[1].sent] == [1000.0, 2000.0, 1000.0]
    relay = _spec([(0, 0), (10, 0), (10, 10), (0, 10)], command="relay", channel=0)
    link = FakeLink()
    SprayDriver(relay, 1).update([link], [[5, 5, 3]])
    assert link.sent == [(MAV_CMD_DO_SET_RELAY, (0.0, 1.0, 0, 0, 0, 0, 0))]


def test_a_run_over_a_field_adds_the_metrics_and_the_spray_state(tmp_path):
    from types import SimpleNamespace

    from gcs_ptpf.field.report import add_field_outputs

    spec = _spec([(0, 0), (100, 0), (100, 20), (0, 20)], pass_bearing=90.0)
    P = _pass(-10, 110, 10.0)
    traj = SimpleNamespace(P=P, t=np.arange(len(P)) * 0.02, spray=None)
    mission = SimpleNamespace(spray=spec, name="t", reference=None)
    metrics: dict = {}
    add_field_outputs(mission, metrics, traj, tmp_path, figures=False)
    assert traj.spray.shape == (len(P), 1) and traj.spray.any() and not traj.spray.all()
    assert metrics["coverage"] == pytest.approx(0.3, abs=0.002)  # switched at the field's ends
    assert set(metrics) >= {"coverage", "overlap", "off_field_m2", "largest_gap_m2", "spray"}
