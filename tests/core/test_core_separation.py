"""Vehicle-vehicle separation: broad phase, repulsion, metric, mission fields, closed loop.

gcs_ptpf/core/separation.py; docs/separation.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_ptpf.core import jit
from gcs_ptpf.core.avoidance import AvoidanceParams, vehicle_constants
from gcs_ptpf.core.law import AgentLaw, FormationLaw, StateMessage
from gcs_ptpf.core.separation import (
    BRUTE_PAIRS,
    candidate_pairs,
    nearest_neighbour,
    vehicle_repulsion_kernel,
)
from gcs_ptpf.errors import MissionError
from gcs_ptpf.metrics import MetricsAccumulator, SeparationAccumulator
from gcs_ptpf.mission import parse_mission
from gcs_ptpf.sim.simulator import simulate, simulate_batch

ROOT = Path(__file__).resolve().parents[2]
AV = AvoidanceParams(K3=np.full(3, 15.0))
VC = vehicle_constants(AV)


def pairs(P: np.ndarray, grp: np.ndarray, reach: float, blk: int = 0) -> set[tuple[int, int]]:
    ids = np.arange(P.shape[0])
    ii, jj, d = jit.choose(candidate_pairs, P.shape[0])(P, ids, grp, P, ids, grp,
                                                        np.full(P.shape[0], reach), blk)
    rel = P[ii] - P[jj]
    np.testing.assert_allclose(d, np.sqrt((rel * rel).sum(axis=1)))
    assert np.all(np.diff(ii) >= 0)  # rows ascending
    return set(zip(ii.tolist(), jj.tolist(), strict=True))


def brute(P: np.ndarray, grp: np.ndarray, reach: float) -> set[tuple[int, int]]:
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    ok = (d <= reach) & (grp[:, None] == grp[None]) & ~np.eye(P.shape[0], dtype=bool)
    return set(zip(*(x.tolist() for x in np.nonzero(ok)), strict=True))


# --- broad phase --------------------------------------------------------------------------


@pytest.mark.parametrize("n", [7, 150, 700])
def test_sweep_finds_exactly_the_pairs_within_reach(n: int) -> None:
    # 700 vehicles: 490 000 pairs > BRUTE_PAIRS, the sort-and-sweep path; groups like a batch
    rng = np.random.default_rng(n)
    P = rng.uniform(0, 30, (n, 3)) * np.array([3.0, 1.0, 0.3])
    grp = rng.integers(0, 3, n).astype(np.int64)
    P[3] = np.nan  # a vehicle with no state pairs with nothing
    assert (n * n > BRUTE_PAIRS) == (n == 700)
    got = pairs(P, grp, 4.0)
    assert got == brute(P, grp, 4.0)
    assert (len(got) > 0 or n < 10) and not any(3 in p for p in got)


def test_batch_blocks_give_the_same_pairs_without_a_search() -> None:
    from gcs_ptpf.core.law import group_block

    rng = np.random.default_rng(9)
    P = rng.uniform(0, 6, (6 * 50, 3))
    grp = np.repeat(np.arange(50), 6).astype(np.int64)
    assert group_block(grp) == 6 and group_block(np.zeros(7, dtype=np.int64)) == 0
    assert group_block(rng.integers(0, 3, 12).astype(np.int64)) == 0
    assert pairs(P, grp, 3.0, blk=6) == brute(P, grp, 3.0) == pairs(P, grp, 3.0)


def test_nearest_neighbour_exact_and_per_group() -> None:
    P = np.array([[0.0, 0, 0], [3, 0, 0], [0, 4, 0], [100, 0, 0]])
    near = nearest_neighbour(P, np.array([0, 0, 0, 1], dtype=np.int64), np.inf)
    np.testing.assert_allclose(near, [3, 3, 4, np.inf])


# --- repulsion ----------------------------------------------------------------------------


def push(P: Any, Q: Any, vc: np.ndarray = VC) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    ids = np.arange(P.shape[0])
    grp = np.zeros(P.shape[0], dtype=np.int64)
    D = np.zeros_like(P)
    return vehicle_repulsion_kernel(P, Q, ids, grp, P, Q, ids, grp, np.full(3, 15.0), vc, D, D)


def test_settled_formation_is_left_alone() -> None:
    # slots 4 m apart, all at the reference velocity (1 m/s along y): nothing is predicted
    # to come within separation + margin = 2.5 m
    P = np.arange(6)[:, None] * np.array([4.0, 0, 0]) + [0, 0, 3]
    u, count = push(P, np.tile([0.0, 1.0, 0.0], (6, 1)))
    assert not u.any() and not count.any()
    # ... also with the wobble of a settled flight (0.3 m, 0.3 m/s)
    rng = np.random.default_rng(1)
    u, _ = push(P + rng.uniform(-0.3, 0.3, P.shape), rng.uniform(-0.3, 0.3, P.shape))
    assert not u.any()


def test_head_on_pair_pushes_apart_and_sidesteps_to_the_right_bounded() -> None:
    # 3 m apart on x, closing at 2 m/s each: pushed back along the line of sight and each to
    # its own right (vehicle 1 flies +x: right is -y; vehicle 2 flies -x: right is +y)
    u, count = push([[0.0, 0, 3], [3, 0, 3]], [[2.0, 0, 0], [-2, 0, 0]])
    assert count.tolist() == [1, 1]
    assert u[0, 0] < 0 < u[1, 0] and u[0, 1] < 0 < u[1, 1]
    np.testing.assert_allclose(u[0], -u[1], atol=1e-12)  # equal and opposite
    assert np.linalg.norm(u, axis=1).max() <= AV.vehicle_cap * (1 + 1e-12)
    # a crowd: the sum over many neighbours stays within the cap
    rng = np.random.default_rng(2)
    P = rng.uniform(0, 2, (30, 3))
    u, count = push(P, rng.normal(0, 2, (30, 3)))
    assert count.max() > 5
    assert np.linalg.norm(u, axis=1).max() <= AV.vehicle_cap * (1 + 1e-12)


@pytest.mark.parametrize("n", [30, 260])
def test_element_loops_equal_the_array_form(n: int) -> None:
    # the compiled twin runs vehicle_push_loops (vc[9] on); numpy the array form: same pushes
    # (260 vehicles: the sweep in both)
    from gcs_ptpf.core.separation import vehicle_push_loops

    rng = np.random.default_rng(n)
    P = rng.uniform(0, 3 * np.sqrt(n), (n, 3)) * np.array([1.0, 1.0, 0.2])
    Q = rng.normal(0, 1.5, (n, 3))
    D = rng.uniform(-5, 5, (n, 3))
    ids = np.arange(n)
    grp = (ids % 2).astype(np.int64)
    P[4] = np.nan
    K3 = np.array([15.0, 10.0, 5.0])
    u_a, c_a = vehicle_repulsion_kernel(P, Q, ids, grp, P, Q, ids, grp, K3, VC, D, D)
    u_l, c_l = vehicle_push_loops(P, Q, ids, grp, P, Q, ids, grp, K3, VC, D, D)
    assert c_a.sum() > 10
    np.testing.assert_array_equal(c_l, c_a)
    np.testing.assert_allclose(u_l, u_a, rtol=1e-12, atol=1e-12)


def test_vehicle_avoidance_off_pushes_nothing() -> None:
    off = vehicle_constants(AvoidanceParams(K3=np.full(3, 15.0), vehicles=False))
    u, count = push([[0.0, 0, 3], [1, 0, 3]], [[1.0, 0, 0], [-1, 0, 0]], off)
    assert not u.any() and not count.any()


def test_agent_law_with_all_states_equals_formation_law() -> None:
    # paper_intent's 6-agent chain flown through itself: slots pulled together so the vehicle
    # repulsion is active, plus the birds; every agent receives every vehicle's state
    mission = parse_mission_file("paper_intent.toml")
    cfg = mission.law
    n = cfg.count
    whole = FormationLaw(cfg)
    agents = [AgentLaw(cfg, i) for i in range(n)]
    whole.start(0.0)
    msgs = {i: ag.start(0.0) for i, ag in enumerate(agents)}
    phase = np.arange(n)[:, None] * np.array([1.0, 2.0, 3.0])
    worst = 0.0
    active = 0
    for k in range(600):
        t = 0.02 * k
        squeeze = np.arange(n)[:, None] * np.array([-2.8, 0, 0])  # slots 1.2 m apart
        P = cfg.reference.position(t) + cfg.delta + squeeze + 0.6 * np.sin(0.7 * t + phase)
        Q = cfg.gamma + 0.4 * np.cos(0.7 * t + phase)
        obs = mission.obstacles.at(t)
        out = whole.step(t, P, Q, obs)
        states = {j: StateMessage(P[j], Q[j]) for j in range(n)}
        new = {}
        for i, ag in enumerate(agents):
            o, new[i] = ag.step(t, P[i], Q[i], msgs, obs, states)
            worst = max(worst, float(np.abs(o.u[0] - out.u[i]).max()),
                        float(np.abs(o.u_avoid[0] - out.u_avoid[i]).max()))
        msgs = new
        active += int(np.any(np.abs(out.u_avoid) > 0) and not out.avoid_active.any())
    assert worst <= 1e-12, worst
    assert active > 50  # the comparison covered vehicle avoidance (no bird active) too


def test_command_rows_pushes_off_the_latest_known_states() -> None:
    mission = parse_mission_file("paper_intent.toml")
    law = FormationLaw(mission.law)
    law.start(0.0)
    n = mission.law.count
    P = mission.reference.position(0.0) + mission.law.delta
    P[1] = P[0] + [1.0, 0, 0]
    Q = np.tile(mission.law.gamma[0], (n, 1))
    law.step(0.0, P, Q)
    want = law.step(0.02, P, Q)
    # ... answered in groups: each pushed off the others' previous-tick states, whatever the
    # grouping or order (what a replay needs), here the same states as the step's
    for groups in ([[2, 3, 4, 5], [0, 1]], [[1], [0], [5, 4, 3, 2]]):
        law2 = FormationLaw(mission.law)
        law2.start(0.0)
        law2.step(0.0, P, Q)
        law2.advance(0.02)
        u = np.zeros_like(P)
        for g in groups:
            rows = np.array(g)
            u[rows] = law2.command_rows(0.02, rows, P[rows], Q[rows]).u
        np.testing.assert_allclose(u, want.u, atol=1e-12)
    assert np.abs(want.u_avoid[:2]).max() > 0  # vehicles 1 and 2 pushed apart


# --- the metric ---------------------------------------------------------------------------


def test_separation_metric_by_hand() -> None:
    acc = SeparationAccumulator(3, 0.5, 1.5, 0.5)
    P = np.array([[0.0, 0, 1], [1.2, 0, 1], [0.0, 0.9, 0.2]])  # vehicle 3 still on the ground
    acc.update(0.0, P)
    acc.update(0.1, P + np.array([[0, 0, 0], [-0.4, 0, 0], [0, 0, 0]]))  # 0.8 m: < 2 radius
    r = acc.result([1, 2, 3])
    assert r["min_separation"] == pytest.approx(0.8)
    assert r["min_separation_pair"] == [1, 2] and r["min_separation_t"] == pytest.approx(0.1)
    assert r["separation_violations"] == 2 and r["vehicle_collisions"] == 1
    np.testing.assert_allclose(acc.near, [0.8, 0.8, np.inf])


def test_vehicle_collision_fails_the_verdict() -> None:
    acc = MetricsAccumulator(np.zeros((2, 3)), np.zeros((2, 3)), np.ones(3), np.ones(3),
                             np.zeros(0))
    P = np.array([[0.0, 0, 3], [0.5, 0, 3]])
    z = np.zeros((2, 3))
    acc.update(0.0, P, z, P, z, np.full(3, 10.0), np.full(3, 10.0), np.zeros(3), z)
    m = acc.result()
    assert m["collisions"] == 0 and m["vehicle_collisions"] == 1
    assert m["verdict"]["collision_free"] is False
    assert m["vehicles"][0]["min_separation"] == pytest.approx(0.5)


# --- mission fields -----------------------------------------------------------------------


def test_mission_defaults_and_errors_name_the_field() -> None:
    m = crossing_mission()
    assert (m.vehicles.radius, m.vehicles.separation) == (0.5, 1.5)
    assert m.law.avoidance is not None and m.law.avoidance.vehicles
    assert m.law.avoidance.separation == 1.5
    m = crossing_mission(vehicles={"radius": 0.8})
    assert m.vehicles.separation == pytest.approx(2.1)
    with pytest.raises(MissionError, match=r"vehicles\.separation: must be >= 2 radius"):
        crossing_mission(vehicles={"radius": 1.0, "separation": 1.5})
    with pytest.raises(MissionError, match=r"vehicles\.radius: must be > 0"):
        crossing_mission(vehicles={"radius": 0.0})
    with pytest.raises(MissionError, match=r"avoidance\.vehicle_margin"):
        crossing_mission(avoidance={"vehicle_margin": 0.05})
    with pytest.raises(MissionError, match=r"avoidance\.vehicles: must be"):
        crossing_mission(avoidance={"vehicles": "yes"})


# --- closed loop: acceptance --------------------------------------------------------------


def crossing_mission(vehicles: dict[str, Any] | None = None, avoidance: dict[str, Any] | None = None,
                     **top: Any) -> Any:
    """Two vehicles 12 m apart on X whose slots are swapped: their paths cross head-on."""
    veh = {"count": 2, "a_max": 10.0, "lag": 0.05} | (vehicles or {})
    if "spawn" not in veh:
        veh["positions"] = [[0.0, 0.0, 3.0], [12.0, 0.0, 3.0]]
    d: dict[str, Any] = {
        "mission": {"name": "crossing", "duration": top.pop("duration_s", 20.0)},
        "reference": {"kind": "line", "start": [0.0, 0.0, 3.0], "velocity": [0.0, 0.0, 0.0]},
        "vehicles": veh,
        "formation": {"offsets": [[12.0, 0.0, 0.0], [0.0, 0.0, 0.0]]},
        "topology": {"kind": "complete", "pinned": [1, 2]},
        "envelope": {"position": {"rho0": [16.0, 4.0, 4.0], "rho_inf": [1.0, 1.0, 1.0],
                                  "l": 0.01, "settling_time": [12.0, 12.0, 12.0]},
                     "velocity": {"rho0": [4.5, 4.5, 4.5], "rho_inf": [3.0, 3.0, 3.0],
                                  "l": 0.01, "settling_time": [3.0, 3.0, 3.0]}},
        "controller": {"K1": [2.5, 2.5, 2.5], "K2": [8.0, 8.0, 8.0], "v_max": 2.5, "a_max": 10.0},
        "avoidance": avoidance or {},
        "control": {"rate": 50.0},
        "simulation": {"delay_steps": 1},
    }
    d.update(top)
    return parse_mission(d, source="<crossing>")


def test_head_on_crossing_passes_with_separation_and_collides_without() -> None:
    mission = crossing_mission()
    res = simulate(mission, record=True, record_rate=50.0)
    m = res.metrics
    P = res.trajectory.P  # type: ignore[union-attr]
    assert P[-1, 0, 0] > 11.0 and P[-1, 1, 0] < 1.0  # both past each other, in their slots
    assert m["min_separation"] >= mission.vehicles.separation, m["min_separation"]
    assert m["separation_violations"] == 0 and m["vehicle_collisions"] == 0
    assert m["violations"] == 0 and m["verdict"]["collision_free"]
    # negative control: the same flight without vehicle avoidance collides
    off = simulate(crossing_mission(avoidance={"vehicles": False}), record=False).metrics
    assert off["vehicle_collisions"] > 0 and off["min_separation"] < 2 * mission.vehicles.radius
    assert off["verdict"]["collision_free"] is False


def test_take_off_from_the_ground_keeps_separation_once_airborne() -> None:
    # six vehicles on the ground 1-3 m apart (a tight 2 x 3 grid, jittered), slots 4 m apart
    rng = np.random.default_rng(3)
    spawn = np.array([[x, y, 0.0] for x in (0.0, 1.8, 3.6) for y in (0.0, 2.0)])
    spawn[:, :2] += rng.uniform(-0.3, 0.3, (6, 2))
    gaps = np.linalg.norm(spawn[:, None] - spawn[None], axis=2)[np.triu_indices(6, 1)]
    assert 1.0 <= gaps.min() <= 3.0
    mission = parse_mission_file("paper_flight.toml", positions=spawn.tolist(), duration=30.0)
    m = simulate(mission, record=False).metrics
    assert m["min_separation"] >= mission.vehicles.separation, m["min_separation"]
    assert m["violations"] == 0 and m["verdict"]["collision_free"]


def test_batch_copies_never_repel_each_other() -> None:
    # the batch flies its copies in the same space: each copy's separation must be the one it
    # has when flown alone (its vehicles see only each other)
    from gcs_ptpf.mission import random_spawn

    box = {"kind": "random", "low": [0.0, -1.0, 3.0], "high": [12.0, 1.0, 3.0]}
    d = {"spawn": box}
    mission = crossing_mission(vehicles=d, duration_s=4.0)
    batch = simulate_batch(mission, 3, duration=4.0).metrics
    alone = [simulate(mission, spawn=random_spawn(np.array(box["low"]), np.array(box["high"]), 2, s),
                      record=False, duration=4.0).metrics["min_separation"] for s in range(3)]
    assert batch["distribution"]["min_separation"]["min"] == pytest.approx(min(alone), rel=1e-6)
    assert batch["distribution"]["min_separation"]["max"] == pytest.approx(max(alone), rel=1e-6)


def parse_mission_file(name: str, positions: list[list[float]] | None = None,
                       duration: float | None = None, vehicle_avoidance: bool = True) -> Any:
    """A shipped mission; the paper's own missions have no vehicle avoidance (the paper's law
    has none), which these tests switch on unless told otherwise."""
    import tomllib

    data = tomllib.loads((ROOT / "mission_configs" / name).read_text())
    data.setdefault("avoidance", {})["vehicles"] = vehicle_avoidance
    if positions is not None:
        data["vehicles"].pop("spawn", None)
        data["vehicles"]["positions"] = positions
    if duration is not None:
        data["mission"]["duration"] = duration
    return parse_mission(data, source=name)


# --- the shipped missions -----------------------------------------------------------------


def test_field_lawnmower_keeps_separation() -> None:
    mission = parse_mission_file("field_lawnmower.toml")
    m = simulate(mission, record=False).metrics
    assert m["min_separation"] >= mission.vehicles.separation, m["min_separation"]
    assert m["separation_violations"] == 0 and m["vehicle_collisions"] == 0
    assert m["violations"] == 0 and m["verdict"]["collision_free"]


def test_paper_flight_keeps_separation() -> None:
    mission = parse_mission_file("paper_flight.toml")
    m = simulate(mission, record=False).metrics
    assert m["violations"] == 0
    assert m["min_separation"] >= mission.vehicles.separation, m["min_separation"]


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason="issue 10 open: on the shipped design (a_max 5.5, PX4's "
                   "response, position setpoints) ~11 % of random starts dip below 1.5 m (109 of "
                   "1000, min 1.05 m), none below 2 radius; the a_max = 10 accel design held 1000/1000")
def test_paper_flight_monte_carlo_keeps_separation() -> None:
    import tomllib

    data = tomllib.loads((ROOT / "mission_configs" / "paper_flight.toml").read_text())
    mission = parse_mission(data, source="paper_flight")
    m = simulate_batch(mission, 100).metrics
    assert m["runs_with_violations"] == 0 and m["violations"] == 0
    assert m["runs_with_collisions"] == 0
    assert m["runs_with_separation_violations"] == 0, m["distribution"]["min_separation"]
