"""The files a run leaves behind: metrics, the record (npz and CSV) and the figures.

Shared by ``gcs-ptpf simulate``, the live loop and the replay, so it knows nothing about the
simulator: it takes a metrics dict (:mod:`gcs_ptpf.metrics`) and a
:class:`~gcs_ptpf.trajectory.Trajectory`, whoever filled them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.metrics import write_metrics
from gcs_ptpf.trajectory import Trajectory

#: trajectory.csv columns, one row per (sample, vehicle), samples major
CSV_COLUMNS: tuple[str, ...] = (
    "t", "vehicle",
    "x", "y", "z",
    "vx", "vy", "vz",
    "ux", "uy", "uz",
    "e1x", "e1y", "e1z",
    "xi1x", "xi1y", "xi1z",
    "xi2x", "xi2y", "xi2z",
)


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars/arrays made plain and non-finite floats made JSON-safe.

    Same convention as :mod:`gcs_ptpf.metrics`: NaN becomes ``null``, ±inf becomes ±1e308
    (strict JSON has neither, and ``write_metrics`` refuses them).
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        f = float(x)
        if math.isnan(f):
            return None
        return f if math.isfinite(f) else (1e308 if f > 0 else -1e308)
    return x


def trajectory_table(traj: Trajectory) -> NDArray[np.float64]:
    """The long-format table of :data:`CSV_COLUMNS` as a (K*N, 20) array."""
    k, n = traj.t.shape[0], traj.count
    e1 = traj.P - traj.q1 - traj.delta[None, :, :]
    numbers = np.array(traj.vehicle_numbers if len(traj.vehicle_numbers) == n else range(1, n + 1),
                       dtype=float)
    cols = [
        np.repeat(traj.t, n)[:, None],
        np.tile(numbers, k)[:, None],
        *(a.reshape(k * n, 3) for a in (traj.P, traj.Q, traj.u, e1, traj.xi1, traj.xi2)),
    ]
    return np.hstack(cols)


def write_trajectory_csv(traj: Trajectory, path: str | Path) -> Path:
    """Write ``trajectory.csv``: a header row, then one row per sample and vehicle."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    table = trajectory_table(traj)
    # %.9g keeps 1 kHz time stamps and sub-millimetre errors exact enough, without padding
    fmt = ["%.9g", "%d", *(["%.9g"] * (len(CSV_COLUMNS) - 2))]
    np.savetxt(p, table, fmt=fmt, delimiter=",", header=",".join(CSV_COLUMNS), comments="")
    return p


def write_run_outputs(
    out_dir: str | Path,
    metrics: dict[str, Any],
    trajectory: Trajectory | None,
    *,
    a_max: float,
    ablation: Trajectory | None = None,
    figures: bool = True,
    title: str | None = None,
) -> dict[str, Path]:
    """Write ``metrics.json``, ``trajectory.npz``, ``trajectory.csv`` and the figures.

    ``a_max`` is the command limit drawn on the acceleration figure (``inf``: none);
    ``ablation`` is the constant-envelope run of the same mission (adds the Fig. 8 comparison);
    ``figures=False`` skips the PNGs; ``title`` prefixes figure titles (default: the metrics'
    ``mission``). Without a trajectory only the metrics are written. Returns name -> path, the
    figures keyed by their file stem (``"top_view"`` ...).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {"metrics": write_metrics(jsonable(metrics), out / "metrics.json")}
    if trajectory is None:
        return paths
    paths["trajectory_npz"] = trajectory.save_npz(out / "trajectory.npz")
    paths["trajectory_csv"] = write_trajectory_csv(trajectory, out / "trajectory.csv")
    if figures:
        from gcs_ptpf.figures import save_all

        label = str(metrics.get("mission", "")) if title is None else title
        sep: dict[str, Any] = {k: float(metrics[k]) for k in ("separation", "vehicle_radius",
                                                            "airborne_height")
                               if metrics.get(k) is not None}
        for path in save_all(trajectory, out, a_max=a_max, ablation=ablation, title=label, **sep):
            paths[path.stem] = path
    return paths
