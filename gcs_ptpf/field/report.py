"""What a run over a field adds to its outputs: spray state, coverage metrics, coverage figure.

Called by ``gcs-ptpf simulate`` and ``gcs-ptpf replay --mission`` when the mission has a
``[spray]`` section, before ``metrics.json`` is written: the trajectory gets its per-sample spray
state (``Trajectory.spray``, saved in ``trajectory.npz``), the metrics get ``coverage``,
``overlap``, ``off_field_m2``, ``largest_gap_m2`` and a ``spray`` block with the details, and
``coverage.png`` shows the field with sprayed, overlapped, missed and off-field cells.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs_ptpf.field.coverage import compute_coverage, coverage_figure
from gcs_ptpf.field.spray import spray_state


def add_field_outputs(mission: Any, metrics: dict[str, Any], trajectory: Any, out: str | Path,
                      figures: bool = True) -> dict[str, Path]:
    """Fill ``metrics`` and ``trajectory.spray`` from the mission's field; the figure's path."""
    spec = mission.spray
    if spec is None or trajectory is None:
        return {}
    on = spray_state(spec, trajectory.P)
    trajectory.spray = on
    t0 = time.perf_counter()
    cov = compute_coverage(spec.field, spec.swath_m, trajectory.P, on)
    m = dict(cov.metrics)
    m["raster_seconds"] = time.perf_counter() - t0
    dt = np.diff(trajectory.t, prepend=trajectory.t[0]) if len(trajectory.t) else np.zeros(0)
    m["spray_seconds"] = [float((dt * on[:, i]).sum()) for i in range(on.shape[1])]
    m["off_field_fraction"] = m["off_field_m2"] / m["field_area_m2"]
    for key in ("coverage", "overlap", "off_field_m2", "largest_gap_m2"):
        metrics[key] = m[key]
    metrics["spray"] = m
    paths: dict[str, Path] = {}
    if figures:
        t = np.linspace(0.0, float(trajectory.t[-1]) if len(trajectory.t) else 0.0, 20000)
        passes = mission.reference.position(t)
        paths["coverage"] = coverage_figure(cov, spec.field, trajectory.P, Path(out) / "coverage.png",
                                            title=f"{mission.name}:", passes=passes)
    return paths
