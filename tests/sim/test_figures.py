"""Figures (gcs_ptpf.figures) and run outputs (gcs_ptpf.sim.outputs) from real and synthetic records."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf import figures
from gcs_ptpf.sim.outputs import CSV_COLUMNS, jsonable, trajectory_table, write_run_outputs
from gcs_ptpf.trajectory import VEHICLE_FIELDS, Trajectory

ROOT = Path(__file__).resolve().parents[2]
FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MAIN_FIGURES = [n for n in figures.FIGURE_NAMES if n != "ablation_errors"]
TIME_FIELDS = (*VEHICLE_FIELDS, "t", "rho1", "rho2", "P_d", "obstacles", "avoid_active")


@pytest.fixture(scope="module")
def runs() -> tuple[Trajectory, Trajectory, dict]:
    """3 s of the flyable paper mission, with the PTPF and with rho = rho0."""
    from gcs_ptpf.mission import load_mission
    from gcs_ptpf.sim.simulator import simulate

    mission = load_mission(FLIGHT)
    res = simulate(mission, duration=3.0)
    abl = simulate(mission, duration=3.0, ablation=True)
    assert res.trajectory is not None and abl.trajectory is not None
    return res.trajectory, abl.trajectory, res.metrics


@pytest.fixture(scope="module")
def traj(runs: tuple[Trajectory, Trajectory, dict]) -> Trajectory:
    return runs[0]


def _slice(traj: Trajectory, sl: slice) -> Trajectory:
    return replace(traj, **{f: getattr(traj, f)[sl] for f in TIME_FIELDS})


def _without_obstacles(traj: Trajectory) -> Trajectory:
    return replace(traj, obstacles=traj.obstacles[:, :0], avoid_active=traj.avoid_active[:, :, :0],
                   radii=traj.radii[:0], dis_saf=0.0)


def _synthetic(k: int, n: int, m: int = 1, seed: int = 0) -> Trajectory:
    """A random record of n vehicles, m obstacles, k samples at 100 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(k) * 0.01
    vec = {f: rng.normal(size=(k, n, 3)) for f in VEHICLE_FIELDS}
    rho = np.ones((k, 3)) * 2.0
    return Trajectory(
        t=t, **vec, rho1=rho, rho2=rho, P_d=np.zeros((k, 3)), obstacles=rng.normal(size=(k, m, 3)),
        avoid_active=np.zeros((k, n, m), dtype=bool), delta=rng.normal(size=(n, 3)),
        radii=np.full(m, 0.3), dis_saf=1.0, settling_time=np.ones(3), vehicle_numbers=list(range(1, n + 1)),
    )


def _assert_png(path: Path) -> None:
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300, (path, img.shape)
    assert float(img[..., :3].std()) > 0.01, f"{path} is blank"


# --- figures -----------------------------------------------------------------------------------


def test_save_all_writes_every_figure_as_png(traj: Trajectory, runs, tmp_path: Path) -> None:
    paths = figures.save_all(traj, tmp_path, a_max=10.0, ablation=runs[1], prefix="run_", title="t")
    assert [p.name for p in paths] == [f"run_{n}.png" for n in figures.FIGURE_NAMES]
    for p in paths:
        _assert_png(p)
    assert figures._SHARED.get() is None  # the shared per-call cache does not outlive the call


def test_panels_per_axis_and_envelopes(traj: Trajectory) -> None:
    fig = figures.position_errors(traj)
    axes = fig.get_axes()
    assert len(axes) == 3
    n = traj.count
    for p, ax in enumerate(axes):
        lines = ax.get_lines()
        assert len(lines) == n + 2  # one per vehicle, then +rho1 and -rho1
        e1 = traj.P[:, 0, p] - traj.q1[:, 0, p] - traj.delta[0, p]
        np.testing.assert_allclose(lines[0].get_ydata(), e1)
        np.testing.assert_allclose(lines[n].get_ydata(), traj.rho1[:, p])
        np.testing.assert_allclose(lines[n + 1].get_ydata(), -traj.rho1[:, p])
        assert "(m)" in ax.get_ylabel()
    assert axes[-1].get_xlabel() == "t (s)"
    assert len(figures.normalised_errors(traj).get_axes()) == 6


def test_vehicle_colours_agree_across_figures(traj: Trajectory) -> None:
    def colours(fig):  # first n lines of the first axes are the vehicles'
        return [line.get_color() for line in fig.get_axes()[0].get_lines()[: traj.count]]

    ref = colours(figures.position_errors(traj))
    assert len(set(map(str, ref))) == traj.count
    for make in (figures.velocities, figures.accelerations, figures.obstacle_distances,
                 figures.normalised_errors):
        assert colours(make(traj)) == ref, make.__name__


def test_acceleration_limit_line_only_when_finite(traj: Trajectory) -> None:
    def limit_lines(fig):
        norm_ax = fig.get_axes()[3]
        return [ln for ln in norm_ax.get_lines() if np.allclose(ln.get_ydata(), 7.5)]

    assert len(figures.accelerations(traj, a_max=7.5).get_axes()) == 4
    assert len(limit_lines(figures.accelerations(traj, a_max=7.5))) == 1
    assert limit_lines(figures.accelerations(traj, a_max=math.inf)) == []


def test_distances_panel_per_obstacle_with_radius_lines(traj: Trajectory) -> None:
    fig = figures.obstacle_distances(traj)
    axes = fig.get_axes()
    assert len(axes) == traj.radii.size == 2
    for b, ax in enumerate(axes):
        assert ax.get_yscale() == "log"
        levels = {round(float(ln.get_ydata()[0]), 6) for ln in ax.get_lines()[traj.count:]}
        assert levels == {round(traj.radii[b], 6), round(traj.radii[b] + traj.dis_saf, 6)}
        d = np.linalg.norm(traj.P[:, 0] - traj.obstacles[:, b], axis=1)
        np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), d)


def test_avoidance_shading_drawn_where_active() -> None:
    tr = _synthetic(200, 3, m=1)
    tr.avoid_active[50:60, 1, 0] = True
    ax = figures.obstacle_distances(tr).get_axes()[0]
    assert len(ax.collections) == 1  # one shaded span: vehicle 2's episode
    tr.avoid_active[:] = False
    assert len(figures.obstacle_distances(tr).get_axes()[0].collections) == 0


def test_ablation_rows_share_y_range(runs) -> None:
    traj, abl, _ = runs
    axes = figures.ablation_errors(traj, abl).get_axes()
    assert len(axes) == 6
    grid = np.array(axes).reshape(3, 2)
    for left, right in grid:
        assert left.get_ylim() == right.get_ylim()
    # the right column plots the constant envelope rho0
    np.testing.assert_allclose(grid[0, 1].get_lines()[traj.count].get_ydata(), abl.rho1[:, 0])
    assert np.ptp(abl.rho1[:, 0]) == 0


def test_no_obstacles(traj: Trajectory, tmp_path: Path) -> None:
    bare = _without_obstacles(traj)
    fig = figures.obstacle_distances(bare)
    assert any("no obstacles" in t.get_text() for t in fig.get_axes()[0].texts)
    paths = figures.save_all(bare, tmp_path)
    assert [p.stem for p in paths] == MAIN_FIGURES  # and no ablation figure without ablation
    assert not (tmp_path / "ablation_errors.png").exists()
    for p in paths:
        _assert_png(p)


@pytest.mark.parametrize("k", [1, 0])
def test_very_short_records(traj: Trajectory, tmp_path: Path, k: int) -> None:
    short = _slice(traj, slice(0, k))
    paths = figures.save_all(short, tmp_path, a_max=10.0, ablation=short)
    assert len(paths) == len(figures.FIGURE_NAMES)
    for p in paths:
        assert p.read_bytes()[:8] == PNG_SIGNATURE


def test_big_swarm_draws_subset_and_band() -> None:
    n = 200
    tr = _synthetic(50, n, m=1)
    ax = figures.position_errors(tr).get_axes()[0]
    vehicle_lines = len(ax.get_lines()) - 2
    assert 1 <= vehicle_lines <= figures.MAX_INDIVIDUAL
    assert len(ax.collections) == 1  # the min-max band over all vehicles
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    e1 = tr.P[:, :, 0] - tr.q1[:, :, 0] - tr.delta[None, :, 0]
    assert band.max() == pytest.approx(e1.max()) and band.min() == pytest.approx(e1.min())
    # the worst vehicle by |xi1| is among the drawn ones
    worst = int(np.argmax(np.abs(tr.xi1).max(axis=(0, 2))))
    labels = figures._plan(tr).labels
    assert f"UAV {worst + 1}" in labels


def test_long_records_are_thinned_keeping_short_episodes() -> None:
    k = 3 * figures.MAX_POINTS + 7
    tr = _synthetic(k, 2, m=1)
    tr.avoid_active[1001, 0, 0] = True  # a one-sample episode
    thin = figures._thin(tr)
    assert thin.t.size <= figures.MAX_POINTS + 1
    assert thin.t[-1] == tr.t[-1]
    assert thin.avoid_active[:, 0, 0].sum() == 1
    ax = figures.velocities(tr).get_axes()[0]
    assert all(len(line.get_xdata()) == thin.t.size for line in ax.get_lines())


def test_importing_the_package_does_not_import_matplotlib() -> None:
    import subprocess
    import sys

    code = "import sys, gcs_ptpf, gcs_ptpf.figures, gcs_ptpf.sim.outputs; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --- outputs -----------------------------------------------------------------------------------


def test_write_run_outputs(runs, tmp_path: Path) -> None:
    traj, abl, metrics = runs
    paths = write_run_outputs(tmp_path / "out", metrics, traj, a_max=10.0, ablation=abl)
    assert set(paths) == {"metrics", "trajectory_npz", "trajectory_csv", *figures.FIGURE_NAMES}
    assert all(p.parent == tmp_path / "out" and p.exists() for p in paths.values())
    loaded = json.loads(paths["metrics"].read_text())
    assert loaded["mission"] == "paper_flight"
    assert loaded["verdict"] == metrics["verdict"]
    _assert_png(paths["ablation_errors"])


def test_npz_round_trip(traj: Trajectory, tmp_path: Path) -> None:
    paths = write_run_outputs(tmp_path, {"mission": "x"}, traj, a_max=math.inf, figures=False)
    back = Trajectory.load_npz(paths["trajectory_npz"])
    for f in (*TIME_FIELDS, "delta", "radii", "settling_time"):
        np.testing.assert_array_equal(getattr(back, f), getattr(traj, f), err_msg=f)
    assert back.dis_saf == traj.dis_saf
    assert back.vehicle_numbers == traj.vehicle_numbers
    assert not list(tmp_path.glob("*.png"))


def test_csv_long_format(traj: Trajectory, tmp_path: Path) -> None:
    paths = write_run_outputs(tmp_path, {}, traj, a_max=math.inf, figures=False)
    lines = paths["trajectory_csv"].read_text().splitlines()
    assert lines[0].split(",") == list(CSV_COLUMNS)
    k, n = traj.t.size, traj.count
    assert len(lines) == 1 + k * n
    data = np.loadtxt(paths["trajectory_csv"], delimiter=",", skiprows=1)
    assert data.shape == (k * n, len(CSV_COLUMNS))
    col = {c: i for i, c in enumerate(CSV_COLUMNS)}
    # samples major, vehicles minor
    np.testing.assert_array_equal(data[:n, col["vehicle"]], traj.vehicle_numbers)
    np.testing.assert_allclose(data[:, col["t"]], np.repeat(traj.t, n), atol=1e-9)
    r = 7 * n + 4  # sample 7, vehicle index 4
    np.testing.assert_allclose(data[r, col["x"]:col["z"] + 1], traj.P[7, 4], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(data[r, col["ux"]:col["uz"] + 1], traj.u[7, 4], rtol=1e-8, atol=1e-9)
    e1 = traj.P[7, 4] - traj.q1[7, 4] - traj.delta[4]
    np.testing.assert_allclose(data[r, col["e1x"]:col["e1z"] + 1], e1, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(data[r, col["xi2x"]:col["xi2z"] + 1], traj.xi2[7, 4], rtol=1e-8,
                               atol=1e-9)
    assert trajectory_table(traj).shape == data.shape


def test_metrics_only_without_trajectory(tmp_path: Path) -> None:
    metrics = {"mission": "m", "bad": [math.nan, math.inf, -math.inf, np.float64(2.5)],
               "flag": np.bool_(True), "n": np.int64(3), "a": np.arange(2)}
    paths = write_run_outputs(tmp_path, metrics, None, a_max=math.inf)
    assert set(paths) == {"metrics"}
    loaded = json.loads(paths["metrics"].read_text())
    assert loaded["bad"] == [None, 1e308, -1e308, 2.5]
    assert loaded["flag"] is True and loaded["n"] == 3 and loaded["a"] == [0, 1]
    assert jsonable({1: (np.float32(0.5),)}) == {"1": [0.5]}
