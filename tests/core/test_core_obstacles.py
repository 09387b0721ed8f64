"""Obstacles as one struct of arrays, and the static vertical cylinder (docs/obstacles.md).

Hand-derived distances and closest approaches to a cylinder's axis, the sphere's numbers kept
bit for bit, the gradient (29)-(30) of the clearance beside a cylinder against finite
differences, the mission section, the pre-flight check, and a closed loop where a pole stands
on a vehicle's path: avoidance keeps it clear, and with avoidance off (the negative control) it
collides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.core.avoidance import (
    obstacle_gradients,
    obstacle_pairs,
    pair_prediction,
)
from gcs_ptpf.core.obstacles import CYLINDER, ObstacleArrays, axis_distance, capsule_approach
from gcs_ptpf.errors import MissionError
from gcs_ptpf.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
C = np.array([1.0, 10.0, 10.0, 0.1, 1e-6, 0.05])  # dis_saf, horizon, a_brake, x_min, eps, sigma


def pole(x: float = 0.0, y: float = 0.0, r: float = 0.3, h: float = 5.0) -> ObstacleArrays:
    return ObstacleArrays(np.array([[x, y, 0.0]]), np.zeros((1, 3)), np.array([r]), np.array([h]),
                          np.array([CYLINDER]))


def test_distance_to_a_cylinder_by_hand() -> None:
    P = np.array([[1.0, 0.0, 2.0],    # beside: the horizontal distance, 1
                  [0.0, 0.5, 7.0],    # above the 5 m top: to the top centre, sqrt(0.25 + 4)
                  [3.0, 4.0, -1.0],   # below the base: to the base centre, sqrt(9 + 16 + 1)
                  [0.6, 0.8, 5.0]])   # level with the top: 1
    d = axis_distance(P, pole())
    np.testing.assert_allclose(d[:, 0], [1.0, np.sqrt(4.25), np.sqrt(26.0), 1.0], rtol=1e-12)
    sphere = pole(h=0.0)._replace(kind=np.zeros(1, dtype=np.int64))
    np.testing.assert_allclose(axis_distance(P, sphere)[:, 0], np.linalg.norm(P, axis=1), rtol=1e-12)


def test_closest_approach_to_a_cylinder_by_hand() -> None:
    rel = np.array([[-5.0, 0.5, 1.0],   # level flight past the pole: miss 0.5 m at s = 5
                    [-5.0, 0.0, 5.0],   # descending onto the 3 m top: hits its centre at s = 5
                    [-5.0, 2.0, 9.0]])  # far above, level: to the top point, sqrt(4 + 36)
    vrel = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, -0.4], [1.0, 0.0, 0.0]])
    dt, dmin, _now = capsule_approach(rel, vrel, np.full(3, 3.0), C)
    np.testing.assert_allclose(dt, [5.0, 5.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(dmin, [0.5, 0.0, np.sqrt(40.0)], atol=1e-12)


def test_spheres_keep_the_printed_prediction_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    P, Q = rng.normal(0, 3, (40, 3)), rng.normal(0, 1, (40, 3))
    ob = ObstacleArrays(rng.normal(0, 3, (3, 3)), rng.normal(0, 1, (3, 3)), np.full(3, 0.4),
                        np.zeros(3), np.zeros(3, dtype=np.int64))
    ii, bb = np.repeat(np.arange(40), 3), np.tile(np.arange(3), 40)
    got = obstacle_pairs(P, Q, ob, ii, bb, C)
    want = pair_prediction(P[ii] - ob.position[bb], Q[ii] - ob.velocity[bb], ob.radius[bb], C)
    for g, w in zip(got[:8], want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_clearance_gradient_beside_a_cylinder_matches_finite_differences() -> None:
    """(29)-(30) adapted: beside the cylinder the line of sight is horizontal; the gradient of
    x = d - R - max(0, -Q_ib)^2 / 2a must match the numbers (it would not without dropping the
    vertical relative velocity from Q_perp: the vehicle climbs here)."""
    ob = pole(h=6.0)
    P = np.array([[1.2, 0.7, 2.5]])
    Q = np.array([[-1.5, -0.3, 0.8]])
    z = np.zeros(1, dtype=np.int64)

    def x(P: np.ndarray, Q: np.ndarray) -> float:
        return float(obstacle_pairs(P, Q, ob, z, z, C)[6][0])

    d, closing, _dt, _dm, _thr, _br, _cl, unit, vrel, beside = obstacle_pairs(P, Q, ob, z, z, C)
    assert beside[0] and closing[0] < 0
    gP, gQ = obstacle_gradients(d, closing, unit, vrel, beside, C[2])
    h = 1e-6
    for a in range(3):
        e = np.zeros((1, 3))
        e[0, a] = h
        assert gP[0, a] == pytest.approx((x(P + e, Q) - x(P - e, Q)) / (2 * h), abs=1e-6)
        assert gQ[0, a] == pytest.approx((x(P, Q + e) - x(P, Q - e)) / (2 * h), abs=1e-6)


MISSION = """
[mission]
name = "pole_crossing"
duration = 12.0
[reference]
kind = "line"
start = [0.0, 0.0, 3.0]
velocity = [0.0, 1.0, 0.0]
[vehicles]
count = 2
a_max = 10.0
positions = [[4.0, 0.0, 3.0], [8.0, 0.0, 3.0]]
[formation]
offset_step = [4.0, 0.0, 0.0]
velocity_offset = [0.0, 0.0, 0.0]
[topology]
kind = "chain"
[filter]
c0 = 2.0
c1 = 6.0
c2 = 12.0
[envelope.position]
rho0 = [3.0, 3.0, 3.0]
rho_inf = [1.0, 1.0, 1.0]
l = [0.01, 0.01, 0.01]
settling_time = [4.0, 4.0, 4.0]
[envelope.velocity]
rho0 = [6.0, 6.0, 6.0]
rho_inf = [3.0, 3.0, 3.0]
l = [0.01, 0.01, 0.01]
settling_time = [3.0, 3.0, 3.0]
[controller]
K1 = [2.5, 2.5, 2.5]
K2 = [8.0, 8.0, 8.0]
v_max = 2.5
a_max = 5.5
[avoidance]
K3 = [15.0, 15.0, 15.0]
dis_saf = 1.0
a_brake = 5.5
[[obstacles]]
name = "pole"
kind = "cylinder"
centre = [4.2, 7.0]
radius = 0.3
height = 6.0
[control]
rate = 50.0
[simulation]
physics_rate = 100.0
"""


def test_a_pole_on_the_path_is_avoided_and_hit_without_avoidance(tmp_path: Path) -> None:
    from gcs_ptpf.sim.simulator import simulate

    f = tmp_path / "pole.toml"
    f.write_text(MISSION)
    mission = load_mission(f)
    assert mission.obstacles.kind.tolist() == [CYLINDER]  # type: ignore[union-attr]
    on = simulate(mission, record=False).metrics
    clear = min(v["obstacles"][0]["min_clearance"] for v in on["vehicles"])
    assert on["collisions"] == 0 and clear >= 0.1, clear  # radius + 0.1 m margin
    assert on["verdict"]["envelopes_held"]
    off = simulate(mission, avoidance=False, record=False).metrics  # negative control
    assert off["collisions"] > 0
    assert min(v["obstacles"][0]["min_clearance"] for v in off["vehicles"]) < 0


def test_cylinder_section_errors(tmp_path: Path) -> None:
    base = MISSION.split("[[obstacles]]")[0]
    tail = "[control]\nrate = 50.0\n"
    for body, what in (('kind = "cylinder"\ncentre = [1.0, 2.0]\nradius = 0.3\n', "height"),
                       ('kind = "cylinder"\ncentre = [1.0, 2.0]\nradius = 0.3\nheight = 2.0\n'
                        'velocity = [1.0, 0.0, 0.0]\n', "velocity"),
                       ('kind = "cylinder"\ncentre = [1.0, 2.0, 0.0]\nradius = 0.3\nheight = 2.0\n',
                        "centre"),
                       ('kind = "cone"\nposition = [1.0, 2.0, 0.0]\nradius = 0.3\n', "kind")):
        f = tmp_path / "bad.toml"
        f.write_text(base + "[[obstacles]]\n" + body + tail)
        with pytest.raises(MissionError, match=what):
            load_mission(f)


def test_check_finds_the_room_round_each_pole() -> None:
    from gcs_ptpf.design.check import cylinder_room

    mission = load_mission(ROOT / "mission_configs" / "orchard_poles.toml")
    found = {f.name: f for f in cylinder_room(mission)}
    assert set(found) == {"room round cylinder 2", "room round cylinder 3"}  # not the tree
    assert all(f.ok for f in found.values())
    assert found["room round cylinder 2"].values["needed"] == pytest.approx(0.1, abs=1e-3)
    # negative control: a 1.5 m trunk on the path needs more than rho1_inf = 1 m of dodge
    from dataclasses import replace

    obs = mission.obstacles
    fat = replace(mission, obstacles=replace(obs, radius=np.where(obs.kind == CYLINDER, 1.5, obs.radius)))
    assert not all(f.ok for f in cylinder_room(fat))


def test_figures_draw_a_cylinder_and_measure_to_its_axis() -> None:
    import matplotlib

    matplotlib.use("Agg")
    from gcs_ptpf import figures
    from gcs_ptpf.trajectory import Trajectory

    k, n = 20, 1
    t = np.arange(k) * 0.1
    P = np.zeros((k, n, 3))
    P[:, 0, 0] = 1.0  # 1 m beside the pole's axis, climbing from 1 m to 9 m (above its 5 m top)
    P[:, 0, 2] = np.linspace(1.0, 9.0, k)
    z3 = np.zeros((k, n, 3))
    traj = Trajectory(t=t, P=P, Q=z3, u=z3, q1=z3, v=z3, xi1=z3, xi2=z3, u_avoid=z3,
                      rho1=np.ones((k, 3)), rho2=np.ones((k, 3)), P_d=np.zeros((k, 3)),
                      obstacles=np.zeros((k, 1, 3)), avoid_active=np.zeros((k, n, 1), dtype=bool),
                      delta=np.zeros((n, 3)), radii=np.array([0.3]), obstacle_heights=np.array([5.0]))
    d = figures._compute_distances(traj)[:, 0, 0]
    np.testing.assert_allclose(d, np.hypot(1.0, np.maximum(P[:, 0, 2] - 5.0, 0.0)), rtol=1e-12)
    fig = figures.tracks_3d(traj)
    assert any("cylinder 1" in tx.get_text() for lg in fig.legends for tx in lg.get_texts())
    assert any("cylinder 1" in tx.get_text() for lg in figures.top_view(traj).legends
               for tx in lg.get_texts())
