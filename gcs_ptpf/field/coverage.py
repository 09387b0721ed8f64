"""Spray coverage from flown tracks, on a raster of the field.

Model: each vehicle carries a boom of width ``W`` across its ground track (a multirotor's spray
pattern is a band under and across it). While spraying, the boom sweeps the quadrilateral
between two consecutive samples ``p_k``, ``p_k+1`` with corners ``p_k +- W/2 n_k`` and
``p_k+1 +- W/2 n_k+1`` (``n``: unit normal to the track at the sample), so a straight pass of
length ``L`` sprays exactly ``L x W`` and a curved one has no wedge gaps. A cell counts as
sprayed by a quadrilateral when its centre is inside it.

A **run** is one vehicle's maximal interval of consecutive spray-on samples (one pass over
the field, or a part of one between two holes). Each cell records the number of *distinct runs*
that sprayed it: a vehicle's own consecutive samples never count twice, two vehicles side by
side or two passes of one vehicle do.

- ``coverage``: fraction of the field's cells (field minus holes) sprayed at least once;
- ``overlap``: fraction of the field's cells sprayed by two or more runs;
- ``off_field_m2``: area sprayed outside the field (beyond its edges and inside its holes);
- ``largest_gap_m2``: the largest 8-connected patch of missed field cells.

Vectorised: tracks are decimated to vertices at most ``step`` apart (W/4, and at every spray
switch), each quadrilateral tests the cell centres of its bounding box in one numpy pass per
chunk of quadrilaterals of equal box size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon

#: cells per swath width at least (the issue's bound: cell <= W / 10)
CELLS_PER_SWATH = 10


@dataclass
class Coverage:
    """The raster and the numbers."""

    x0: float
    y0: float
    cell: float
    in_field: NDArray[np.bool_]  # (ny, nx)
    count: NDArray[np.int32]  # (ny, nx) distinct runs that sprayed each cell
    metrics: dict[str, Any]


def default_cell(swath_m: float) -> float:
    """Grid cell: W / 10, capped at 0.2 m and rounded down to a centimetre."""
    return max(0.01, math.floor(min(0.2, swath_m / CELLS_PER_SWATH) * 100) / 100)


def field_raster(field: MultiPolygon, cell: float, margin: float,
                 bounds: tuple[float, float, float, float] | None = None
                 ) -> tuple[float, float, int, int, NDArray[np.bool_]]:
    """Grid over ``bounds`` (default: the field's) + margin: (x0, y0, nx, ny, in_field)."""
    minx, miny, maxx, maxy = field.bounds if bounds is None else bounds
    x0, y0 = math.floor((minx - margin) / cell) * cell, math.floor((miny - margin) / cell) * cell
    nx = math.ceil((maxx + margin - x0) / cell)
    ny = math.ceil((maxy + margin - y0) / cell)
    xs = x0 + (np.arange(nx) + 0.5) * cell
    ys = y0 + (np.arange(ny) + 0.5) * cell
    shapely.prepare(field)
    inside = np.zeros((ny, nx), dtype=bool)
    # rows in blocks: contains_xy on a few million points at once is fine, but keep memory flat
    block = max(1, 2_000_000 // max(nx, 1))
    for r in range(0, ny, block):
        yy = ys[r:r + block]
        X, Y = np.meshgrid(xs, yy)
        inside[r:r + block] = shapely.contains_xy(field, X, Y)
    return x0, y0, nx, ny, inside


def spray_runs(P: NDArray[np.float64], on: NDArray[np.bool_]) -> list[NDArray[np.float64]]:
    """Each vehicle's spray runs: (K, N, 2|3) positions, (K, N) state -> list of (k, 2) tracks."""
    runs = []
    for i in range(P.shape[1]):
        s = on[:, i].astype(np.int8)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], s, [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a >= 2:
                runs.append(P[a:b, i, :2])
    return runs


def _decimate(track: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """Vertices of a track at most ~step apart in arc length (first and last kept)."""
    d = np.linalg.norm(np.diff(track, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    if s[-1] <= step:
        return track[[0, -1]] if s[-1] > 0 else track[:1]
    keep = np.unique(np.concatenate([
        np.searchsorted(s, np.arange(0.0, s[-1], step)), [len(track) - 1]]))
    return track[keep]


def _normals(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit normals to a polyline at its vertices (central directions)."""
    d = np.diff(v, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t = np.vstack([d[:1], d[:-1] + d[1:], d[-1:]])
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def _quads(track: NDArray[np.float64], half: float, step: float) -> NDArray[np.float64]:
    """(M, 4, 2) boom quadrilaterals of one run, corners in order around."""
    v = _decimate(track, step)
    if len(v) < 2:
        return np.zeros((0, 4, 2))
    n = _normals(v) * half
    a, b = v[:-1], v[1:]
    na, nb = n[:-1], n[1:]
    q = np.stack([a - na, b - nb, b + nb, a + na], axis=1)
    return q


def _stamp(quads: NDArray[np.float64], x0: float, y0: float, cell: float, nx: int, ny: int
           ) -> NDArray[np.int64]:
    """Flat indices of the cells whose centres are inside any of the quads (one run)."""
    if len(quads) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = np.floor((quads.min(axis=1) - (x0, y0)) / cell - 0.5).astype(np.int64)
    hi = np.ceil((quads.max(axis=1) - (x0, y0)) / cell - 0.5).astype(np.int64)
    lo = np.clip(lo, 0, [nx - 1, ny - 1])
    hi = np.clip(hi, 0, [nx - 1, ny - 1])
    size = hi - lo + 1
    wmax, hmax = int(size[:, 0].max()), int(size[:, 1].max())
    out = []
    # chunks of quads, each tests a (hmax, wmax) window of cell centres at its box corner
    chunk = max(1, 4_000_000 // (wmax * hmax))
    ix = np.arange(wmax)
    iy = np.arange(hmax)
    for c in range(0, len(quads), chunk):
        q = quads[c:c + chunk]
        l0 = lo[c:c + chunk]
        cx = l0[:, 0, None, None] + ix[None, None, :]  # (m, 1, w)
        cy = l0[:, 1, None, None] + iy[None, :, None]  # (m, h, 1)
        px = x0 + (cx + 0.5) * cell
        py = y0 + (cy + 0.5) * cell
        # orientation of the quad (the boom may run either way round): sign of its area
        e1, e3 = q[:, 1] - q[:, 0], q[:, 3] - q[:, 0]
        area = e1[:, 0] * e3[:, 1] - e1[:, 1] * e3[:, 0]
        sgn = np.where(area >= 0, 1.0, -1.0)[:, None, None]
        inside = np.ones((len(q), hmax, wmax), dtype=bool)
        for e in range(4):
            p0, p1 = q[:, e], q[:, (e + 1) % 4]
            ex, ey = (p1 - p0)[:, 0, None, None], (p1 - p0)[:, 1, None, None]
            cr = ex * (py - p0[:, 1, None, None]) - ey * (px - p0[:, 0, None, None])
            inside &= sgn * cr >= 0
        valid = (cx <= hi[c:c + chunk, 0, None, None]) & (cy <= hi[c:c + chunk, 1, None, None])
        inside &= valid & (cx < nx) & (cy < ny)
        m, r, k = np.nonzero(inside)
        out.append((cy[m, r, 0] * nx + cx[m, 0, k]).astype(np.int64))
    return np.concatenate(out)  # may repeat a cell (shared quad edges): the caller dedups


def compute_coverage(field: MultiPolygon, swath_m: float, P: NDArray[np.float64],
                     on: NDArray[np.bool_], cell: float | None = None) -> Coverage:
    """Rasterise the swaths of tracks ``P`` (K, N, >= 2) while ``on`` (K, N); the numbers."""
    from scipy import ndimage

    cell = default_cell(swath_m) if cell is None else float(cell)
    # the grid holds the field and every sprayed sample's boom, so off-field spray is all counted
    bounds = list(field.bounds)
    sprayed_xy = P[..., :2][on]
    if len(sprayed_xy):
        bounds[:2] = np.minimum(bounds[:2], sprayed_xy.min(axis=0))
        bounds[2:] = np.maximum(bounds[2:], sprayed_xy.max(axis=0))
    x0, y0, nx, ny, in_field = field_raster(field, cell, margin=swath_m, bounds=tuple(bounds))
    half = 0.5 * swath_m
    step = max(swath_m / 4, 2 * cell)
    runs = spray_runs(P, on)
    flat = np.zeros(nx * ny, dtype=np.int32)
    stamp = np.zeros(nx * ny, dtype=bool)  # one run's cells: a run counts once per cell
    for r in runs:
        idx = _stamp(_quads(r, half, step), x0, y0, cell, nx, ny)
        stamp[idx] = True
        flat += stamp
        stamp[idx] = False
    count = flat.reshape(ny, nx)
    a = cell * cell
    field_cells = int(in_field.sum())
    sprayed = count > 0
    missed = in_field & ~sprayed
    labels, nlab = ndimage.label(missed, structure=np.ones((3, 3), dtype=int))
    sizes = np.bincount(labels.ravel())[1:] if nlab else np.zeros(0, dtype=int)
    metrics = {
        "coverage": float((in_field & sprayed).sum() / field_cells) if field_cells else None,
        "overlap": float((in_field & (count >= 2)).sum() / field_cells) if field_cells else None,
        "off_field_m2": float((sprayed & ~in_field).sum() * a),
        "largest_gap_m2": float(sizes.max() * a) if sizes.size else 0.0,
        "field_area_m2": float(field.area),
        "raster_field_area_m2": float(field_cells * a),
        "sprayed_field_m2": float((in_field & sprayed).sum() * a),
        "missed_patches": int(nlab),
        "spray_runs": len(runs),
        "cell_m": cell,
        "swath_m": float(swath_m),
    }
    return Coverage(x0, y0, cell, in_field, count, metrics)


def coverage_figure(cov: Coverage, field: MultiPolygon, P: NDArray[np.float64],
                    path: str | Path, title: str = "", passes: NDArray[np.float64] | None = None
                    ) -> Path:
    """The field with sprayed (green), overlapped (orange), missed (red), off-field (grey)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    img = np.zeros(cov.count.shape, dtype=np.int8)  # 0 nothing
    img[cov.in_field & (cov.count == 0)] = 1  # missed
    img[cov.in_field & (cov.count == 1)] = 2  # sprayed once
    img[cov.in_field & (cov.count >= 2)] = 3  # overlap
    img[~cov.in_field & (cov.count > 0)] = 4  # off-field spray
    cmap = ListedColormap(["white", "#d62728", "#8fd18f", "#ff9f1c", "#9e9e9e"])
    ny, nx = cov.count.shape
    extent = (cov.x0, cov.x0 + nx * cov.cell, cov.y0, cov.y0 + ny * cov.cell)
    fig, ax = plt.subplots(figsize=(9, 9 * ny / max(nx, 1) + 0.8))
    ax.imshow(img, origin="lower", extent=extent, cmap=cmap, vmin=0, vmax=4,
              interpolation="nearest")
    for poly in field.geoms:
        ax.plot(*poly.exterior.xy, color="k", lw=1.2)
        for h in poly.interiors:
            ax.plot(*h.xy, color="k", lw=1.0, ls="--")
    if passes is not None:
        ax.plot(passes[:, 0], passes[:, 1], color="#1f77b4", lw=0.6, alpha=0.7, label="leader path")
    for i in range(P.shape[1]):
        ax.plot(P[:, i, 0], P[:, i, 1], lw=0.4, color="#333333", alpha=0.5)
    m = cov.metrics
    ax.set_title(f"{title} coverage {100 * (m['coverage'] or 0):.2f} %, overlap "
                 f"{100 * (m['overlap'] or 0):.2f} %, off-field {m['off_field_m2']:.0f} m², "
                 f"largest gap {m['largest_gap_m2']:.2f} m²\n(green once, orange overlap, "
                 "red missed, grey off-field)", fontsize=9)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_aspect("equal")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, dpi=130)
    plt.close(fig)
    return p
